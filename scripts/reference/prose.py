"""The prose of the reference pages: what each scenario and campaign key means (the
kind, default, bounds and unit come from the code)."""

from __future__ import annotations

# --------------------------------------------------------------------------- prose
#: What each scenario key means (the kind, default, bounds and unit come from the code).
SCENARIO_DOC: dict[str, str] = {
    "name": "The scenario's name (logs and tables show it).",
    "description": "Free text: what the scenario is and where its numbers come from.",
    "string": "The drillstring: its sections, top to bottom, and the two inertias.",
    "string.sections": (
        "The uniform sections, from the top drive down to the BHA (or `tally`: give exactly one)."
    ),
    "string.sections[].length_m": "Length of the section (rounded to whole grid cells).",
    "string.sections[].area_m2": "Cross-section area of the steel.",
    "string.sections[].polar_moment_m4": "Polar moment of area J.",
    "string.sections[].shear_modulus_pa": "Shear modulus G.",
    "string.sections[].density_kg_m3": "Density ρ of the steel.",
    "string.sections[].outer_radius_m": (
        "Outer radius r_o, the lever arm of the side-force friction; left out: from the "
        "area and polar moment of a tube."
    ),
    "string.tally": (
        "The string as a tally of components (OD, ID, length, grade) in a CSV file instead of "
        "`sections`: [Your own well](../howto/well.md)."
    ),
    "string.tally.file": (
        "The tally CSV, next to the scenario file or shipped in `plant_emulator/data/`."
    ),
    "string.tally.order": (
        "The order of the file's lines: `bit_up` (the bit first, as a BHA tally is written) "
        "or `surface_down`."
    ),
    "string.tally.diameter_unit": (
        "`in` or `mm`: the OD and ID unit where the header does not give one (`OD (in)`)."
    ),
    "string.tally.length_unit": (
        "`m` or `ft`: the length unit where the header does not give one (`Length (ft)`)."
    ),
    "string.tally.min_section_m": (
        "Components shorter than this are lumped with their neighbours into one section "
        "with the same length, mass, volume, inertia and torsional compliance."
    ),
    "string.top_drive_inertia_kgm2": "Inertia of the top drive, I_TD.",
    "string.bha_inertia_kgm2": (
        "Inertia lumped at the bit end of the string, I_BHA (with a tally that lists the BHA, "
        "only what the tally leaves out)."
    ),
    "string.damping_per_s": "Viscous damping k_t of the string (not in the paper's Table 1).",
    "friction": "Coulomb side-force friction; the whole block left out: a frictionless string.",
    "friction.mu_static": "Static friction factor μ_s (≥ μ_k).",
    "friction.mu_kinetic": "Kinetic friction factor μ_k.",
    "friction.omega_c_rad_s": "Speed band ±ω_c within which a cell can stick.",
    "friction.survey": (
        "The well survey: a CSV file name, or a mapping with `file` and the keys below. "
        "Next to the scenario file or shipped in `plant_emulator/data/`; MWD exports are "
        "read as they are ([Your own well](../howto/well.md)); the normal force follows "
        "from the soft-string model. Give exactly one of `survey` and `normal_force_n_per_m`."
    ),
    "friction.survey.file": "The survey CSV.",
    "friction.survey.md_unit": (
        "`m`, `ft` or `usft`: the MD unit where the header does not give one (`MD (ft)`)."
    ),
    "friction.survey.extend_to_bit": (
        "A survey that ends above the bit is an error; `true`: the well goes on straight, "
        "in the last station's direction, down to the bit."
    ),
    "friction.survey.tvd_tolerance_m": (
        "How far a TVD column may be from the TVD of minimum curvature before the file is "
        "refused (another unit, column or method)."
    ),
    "friction.mud_density_kg_m3": "Mud density for the buoyed weight (with `survey`).",
    "friction.mud_density_sg": "The mud density as a specific gravity (instead of kg/m³).",
    "friction.mud_density_ppg": "The mud density in pounds per US gallon (instead of kg/m³).",
    "friction.normal_force_n_per_m": (
        "Normal force per metre as `[md_m, N/m]` points, linear in between (instead of a survey)."
    ),
    "grid": "The plant's grid.",
    "grid.cells": (
        "Cells asked for in total; the time step follows, and each section gets a whole "
        "number of cells (the plant reports the lengths it simulates)."
    ),
    "reference": "The downhole speed reference: steps, in time order, from 0 rpm.",
    "reference[].at_s": "When the step starts.",
    "reference[].to_rpm": "The speed it goes to.",
    "reference[].ramp_s": "Length of the smooth (mollifier) ramp.",
    "duration_s": "Simulated time of a run.",
    "control_period_s": "Control period: one PLANT_MEAS and one TORQUE_CMD per period.",
    "seed": "Seed of everything random (link jitter and drops, measurement noise).",
    "actuator": "The top drive's motor.",
    "actuator.torque_limit_nm": "Symmetric motor torque limit.",
    "actuator.drive": (
        "The drive's dynamics between the command and the torque applied (limits, slew, "
        "torque loop: docs/plant/drive-dynamics.md); left out: the command is applied as it "
        "is. `{}` turns it on with the defaults below."
    ),
    "actuator.drive.time_constant_s": "Time constant τ_d of the torque loop (0: none).",
    "actuator.drive.slew_nm_per_s": "Largest rate of change of the torque reference (0: none).",
    "actuator.drive.power_limit_w": (
        "Largest |torque × top-drive speed|, motoring and braking (0: none)."
    ),
    "controller": (
        "The control law: `name` and its parameters (below, per law); `--controller NAME` "
        "replaces the block."
    ),
    "controller.name": "A registered controller (the tables below).",
    "link": "Link impairments between the nodes, per direction.",
    "link.command": "The command path, controller → plant (what `--latency-ms` … set).",
    "link.measurement": "The measurement path, plant → controller.",
    "link.seed": "Seed of the link's jitter and drops.",
    **{
        f"link.{path}.{key}": text
        for path in ("command", "measurement")
        for key, text in {
            "latency_s": "Fixed latency (in lockstep: whole control periods).",
            "jitter_s": "Seeded uniform jitter added to the latency, [0, jitter_s].",
            "drop_probability": "Probability that a frame is dropped, [0, 1).",
            "torque_lsb_nm": "Torque quantisation step (0: none).",
            "speed_lsb_rad_s": "Speed quantisation step (0: none).",
        }.items()
    },
}


#: Defaults the code takes from elsewhere in the document (the trace sees only a value).
SCENARIO_DEFAULT_NOTES = {"link.seed": "the scenario's `seed`"}


#: The kind of the keys the code reads as they are and checks by hand (``raw``).
RAW_KINDS = {
    "friction.normal_force_n_per_m": "list",
    "friction.survey.extend_to_bit": "boolean",
    "defaults.disturbance_rejection": "string",
    "defaults.set": "mapping",
    "criteria": "mapping",
    "overrides": "list",
    "overrides[].match": "mapping",
    "overrides[].criteria": "mapping",
    "overrides[].set": "mapping",
    "expect_fail": "list",
    "report.heatmaps": "list",
    "ecus.<NAME>.command": "list",
}


#: What each campaign key means.
CAMPAIGN_DOC: dict[str, str] = {
    "name": "The campaign's name (output folder, JUnit suite).",
    "description": "Free text.",
    "matrix": (
        "The cases are the product of these lists. Keys: `scenario` (required), "
        "`controller`, the link and setting keys below, or any scenario path as `--set` "
        "takes it."
    ),
    "ecus": (
        "ECUs the bench starts for the `external:NAME` controllers of the matrix (HIL buses "
        "only: `bus: remote` or `socketcan:IFACE`), by NAME."
    ),
    "ecus.<NAME>": "How to start the ECU of `external:NAME`.",
    "ecus.<NAME>.command": (
        "The ECU's command, a list of arguments (no shell), run in the campaign file's folder "
        "once the case's bus is up; `{python}` (the bench's interpreter), `{interface}`, "
        "`{channel}` and `{node_offset}` are filled in, and `CAN_INTERFACE`/`CAN_CHANNEL` set."
    ),
    "ecus.<NAME>.exit_timeout_s": (
        "After BENCH_CTRL STOP, how long it may take to exit before it is killed (the case "
        "an `error`, as for a non-zero exit)."
    ),
    "defaults": "How every case runs.",
    "defaults.clock": "`lockstep` or `realtime` (realtime: HIL buses only).",
    "defaults.bus": (
        "`virtual` (in-process, the default), `remote` (the HIL run over a loopback relay) "
        "or `socketcan:IFACE`."
    ),
    "defaults.control_period_ms": "Control period of every case (left out: the scenario's).",
    "defaults.duration_s": "Simulated time of every case (left out: the scenario's).",
    "defaults.timeout_s": "Wall time a case may take before it is an `error`.",
    "defaults.profile_hz": "String profiles recorded per simulated second.",
    "defaults.disturbance_rejection": (
        "`auto` (on where the scenario has friction, with the scenario's adjustments), "
        "`on` or `off`."
    ),
    "defaults.set": "Scenario overrides (or setting keys) for every case, `{path: value}`.",
    "criteria": "Bounds on the run metrics, `metric: {max: …, min: …}`.",
    "criteria.<metric>.max": "Upper bound (the metric must be ≤).",
    "criteria.<metric>.min": "Lower bound (the metric must be ≥).",
    "overrides": "Criteria and settings for the cases that match a partial case.",
    "overrides[].match": "A partial case: matrix keys and a value or a list of values (any of).",
    "overrides[].criteria": "Criteria merged per metric; `null` drops one.",
    "overrides[].set": "Settings or scenario overrides for the matching cases.",
    "expect_fail": (
        "Partial cases expected to fail, each with an optional `reason`; "
        "one that passes is an `xpass`, a failure."
    ),
    "report": "How `drillbench report` draws the campaign.",
    "report.heatmaps": "Heat maps of a metric over two matrix keys.",
    "report.heatmaps[].x": "Matrix key on the x axis.",
    "report.heatmaps[].y": "Matrix key on the y axis.",
    "report.heatmaps[].panel": "Matrix key with one panel per value (optional).",
    "report.heatmaps[].metric": "The metric coloured.",
}
