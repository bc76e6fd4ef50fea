"""The generated well population: seeded, physically plausible, written as scenario files a
user reruns by hand, and a campaign matrix over it (``drillbench campaign``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from bench.campaign.expand import expand
from bench.campaign.population import (
    BREAKAWAY_SHARE_MAX,
    DRIVE_LIMITS_NM,
    PopulationSpec,
    draw_population,
    read_index,
    write_population,
)
from bench.campaign.spec import build_campaign, load_campaign, reseeded
from bench.campaign.wellpath import SHAPES
from bench.cli.main import main
from bench.config import load_scenario
from bench.errors import ConfigError
from controllers.transfer import friction_torque_nm

SIXTY = draw_population(PopulationSpec(1, 60))
#: Run this file first (tests/conftest.py): a minute of one worker.
SCHEDULE_FIRST = "a minute of one worker (the wells' first periods, a campaign sample)"


def test_the_same_seed_writes_the_same_files_and_well_k_does_not_depend_on_the_size(tmp_path):
    a = write_population(PopulationSpec(3, 4), tmp_path / "a")
    b = write_population(PopulationSpec(3, 4), tmp_path / "b")
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    assert all((a / n).read_bytes() == (b / n).read_bytes() for n in names)
    bigger = draw_population(PopulationSpec(3, 6))
    assert [w.document for w in bigger[:4]] == [
        yaml.safe_load((a / f"well-00{k}.yaml").read_text()) for k in range(4)
    ]
    other = draw_population(PopulationSpec(4, 4))
    assert [w.document for w in other] != [w.document for w in bigger[:4]]


def test_the_population_spans_the_issues_ranges():
    features = [w.features for w in SIXTY]
    assert {f["shape"] for f in features} == set(SHAPES)
    md = [f["md_m"] for f in features]
    assert min(md) >= 1000 and max(md) <= 6000 and max(md) - min(md) > 4000
    assert {f["sections"] for f in features} == {2, 3, 4}
    assert sum(f["equal_times"] for f in features) >= 5  # heavy-weight and collar alike
    assert all(f["breakaway_ratio"] < BREAKAWAY_SHARE_MAX for f in features)
    ratios = sorted(f["breakaway_ratio"] for f in features)
    assert ratios[5] < 0.2 and ratios[-5] > 0.6  # light and heavy frictions against the drive
    lo, hi = DRIVE_LIMITS_NM
    assert all(lo <= f["torque_limit_nm"] <= hi for f in features)
    assert all(f["mu_kinetic"] <= f["mu_static"] for f in features)
    assert any(f["mu_kinetic"] == f["mu_static"] for f in features)  # no velocity weakening


def test_a_written_well_is_an_ordinary_scenario_its_index_describes(tmp_path):
    folder = write_population(PopulationSpec(1, 3), tmp_path)
    index = {row["name"]: row for row in read_index(folder)}
    for name, row in index.items():
        scenario = load_scenario(str(folder / f"{name}.yaml"))
        string = scenario.string
        # the index's break-away is the scenario's, recomputed from its survey by the loader
        static = friction_torque_nm(string, static=True)
        assert static == pytest.approx(float(row["static_nm"]), abs=1.0)
        assert static < BREAKAWAY_SHARE_MAX * scenario.torque_limit_nm
        assert string.length_m == pytest.approx(float(row["md_m"]))
        assert len(string.sections) == int(row["sections"])
        assert scenario.survey_path == folder / f"{name}.csv"
    # and reruns by hand
    path = folder / "well-001.yaml"
    assert main(["simulate", str(path), "--duration", "1", "--quiet"]) == 0


def _population_campaign(tmp_path, **extra) -> object:
    doc = {
        "name": "few-wells",
        "matrix": {
            "scenario": {"population": {"seed": 2, "wells": 2}},
            "controller": ["ztorque_ff", "mid"],
            "disturbance_rejection": ["on"],
        },
        "defaults": {"duration_s": 40, "profile_hz": 0},
        "criteria": {"stick_slip_events": {"max": 0}, "torque_limit_fraction": {"max": 0.1}},
        **extra,
    }
    path = tmp_path / "few-wells.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_a_campaign_matrix_over_generated_wells(tmp_path):
    path = _population_campaign(tmp_path)
    campaign = load_campaign(str(path))
    assert campaign.population == PopulationSpec(2, 2)
    cases = expand(campaign, tmp_path / "populations")
    assert [c.name for c in cases] == [
        "well-000/ztorque_ff + DR",
        "well-000/mid + DR",
        "well-001/ztorque_ff + DR",
        "well-001/mid + DR",
    ]
    folder = tmp_path / "populations" / PopulationSpec(2, 2).folder_name
    assert cases[0].spec.scenario_source == str(folder / "well-000.yaml")
    again = reseeded(campaign, 5)
    assert again.population == PopulationSpec(5, 2)
    other = expand(again, tmp_path / "populations")
    assert other[0].spec.scenario_document != cases[0].spec.scenario_document


@pytest.mark.parametrize(
    ("population", "message"),
    [
        ({"seed": -1, "wells": 3}, r"seed: must be >= 0"),
        ({"seed": 1, "wells": 0}, r"wells: must be >= 1"),
        ({"seed": 1, "wells": 5000}, r"wells: must be <= 1000"),
        ({"seed": 1, "wells": 3, "shape": "J"}, r"shape: unknown key"),
        ({"seed": 1}, r"wells: missing required key"),
    ],
)
def test_a_bad_population_names_the_key(population, message):
    doc = {"name": "x", "matrix": {"scenario": {"population": population}}}
    with pytest.raises(ConfigError, match=message):
        build_campaign(doc, "x.yaml", "x.yaml")


def test_seed_without_a_population_is_refused():
    with pytest.raises(ConfigError, match=r"--seed 3: paper\.yaml has no generated population"):
        reseeded(load_campaign("paper"), 3)


def test_the_campaign_runs_a_seeded_sample_without_an_error(tmp_path, monkeypatch):
    """The CI sample: two wells, two laws with the rejection, 40 s, two workers, through the
    command; every case completes (pass or fail, never an error, a crash or a hang)."""
    monkeypatch.chdir(tmp_path)  # the wells go to ./logs/populations
    path = _population_campaign(tmp_path)
    out = tmp_path / "out"
    code = main(["campaign", str(path), "--out", str(out), "--workers", "2", "--quiet"])
    summary = json.loads((out / "summary.json").read_text())
    verdicts = [c["verdict"] for c in summary["cases"]]
    assert len(verdicts) == 4 and "error" not in verdicts, verdicts
    assert code == (0 if set(verdicts) == {"pass"} else 1)
    assert (tmp_path / "logs" / "populations" / PopulationSpec(2, 2).folder_name).is_dir()


def test_the_built_in_wells_campaign_covers_every_law_with_and_without_the_rejection():
    campaign = load_campaign("wells")
    assert campaign.population.wells >= 50
    axes = {a.key: a.values for a in campaign.matrix}
    assert set(axes["controller"]) == {
        "stiff_pi", "softtorque", "ztorque", "ztorque_ff", "mid", "recursive"
    }  # fmt: skip
    assert set(axes["disturbance_rejection"]) == {"on", "off"}
    metrics = {c.metric for c in campaign.criteria}
    assert {"torque_rate_rms_nm_s", "torque_limit_fraction", "torque_hf_pp_nm"} <= metrics
    # the bit must turn at the plan: a stuck bit neither oscillates nor slips
    assert {"stick_slip_events", "residual_osc_rpm", "plateau_offset_rpm"} <= metrics


def _first_period_fe_s(string, elements_per_section: int = 400) -> float:
    """The first torsional period with the top held, by finite elements (linear shaft
    elements, consistent inertia, the BHA lumped at the bottom): an independent check of
    the transfer-matrix root behind the time plan."""
    from scipy.linalg import eigh

    n = len(string.sections) * elements_per_section
    stiffness = np.zeros((n + 1, n + 1))
    inertia = np.zeros((n + 1, n + 1))
    node = 0
    for section in string.sections:
        le = section.length_m / elements_per_section
        k = section.shear_modulus_pa * section.polar_moment_m4 / le
        m = section.density_kg_m3 * section.polar_moment_m4 * le / 6.0
        for _ in range(elements_per_section):
            idx = np.ix_([node, node + 1], [node, node + 1])
            stiffness[idx] += k * np.array([[1.0, -1.0], [-1.0, 1.0]])
            inertia[idx] += m * np.array([[2.0, 1.0], [1.0, 2.0]])
            node += 1
    inertia[n, n] += string.bha_inertia_kgm2
    lowest = eigh(stiffness[1:, 1:], inertia[1:, 1:], eigvals_only=True, subset_by_index=[0, 0])
    return 2.0 * math.pi / math.sqrt(lowest[0])


def test_each_wells_time_plan_gives_its_plateaus_six_first_mode_periods(tmp_path):
    """The written files' reference and duration: the paper's plan (20 s, 40 s plateaus,
    10 s ramps) stretched by max(1, 6·T1/40 s), T1 from finite elements; the header says
    so with the numbers; a short string keeps the paper's plan."""
    folder = write_population(PopulationSpec(1, 12), tmp_path)
    index = {row["name"]: row for row in read_index(folder)}
    stretched = 0
    for name, row in index.items():
        path = folder / f"{name}.yaml"
        scenario = load_scenario(str(path))
        period = _first_period_fe_s(scenario.string)
        assert float(row["first_period_s"]) == pytest.approx(period, rel=2e-3)
        stretch = max(1.0, 6.0 * period / 40.0)
        assert float(row["time_stretch"]) == pytest.approx(stretch, abs=2e-3)
        first, second = scenario.document["reference"]
        assert first["at_s"] == 20.0
        assert second["at_s"] == pytest.approx(20.0 + 40.0 * stretch, abs=0.2)
        assert first["ramp_s"] == second["ramp_s"] == pytest.approx(10.0 * stretch, abs=0.1)
        assert scenario.duration_s == pytest.approx(20.0 + 80.0 * stretch, abs=0.3)
        header = " ".join(line[2:] for line in path.read_text().splitlines() if line[:2] == "# ")
        assert f"stretched by {float(row['time_stretch']):g} = max(1, 6 x T1 / 40 s)" in header
        assert f"T1 = {float(row['first_period_s']):.2f} s" in header
        stretched += stretch > 1.0
    assert 0 < stretched < len(index)  # long strings stretched, short ones not


def test_the_wells_campaign_runs_each_well_for_its_own_time_plan(tmp_path):
    """Through the command line: no campaign-wide duration, so a stretched well runs its
    own (the metrics' windows start at its reference changes)."""
    campaign = load_campaign("wells")
    assert campaign.defaults.duration_s is None
    folder = write_population(PopulationSpec(1, 1), tmp_path)  # well-000: 4827 m, T1 9 s
    scenario = load_scenario(str(folder / "well-000.yaml"))
    first, second = scenario.document["reference"]
    assert second["at_s"] > 60.0 and scenario.duration_s > 100.0
    out = tmp_path / "m.json"
    code = main(["simulate", str(folder / "well-000.yaml"), "--metrics", str(out), "--quiet"])
    assert code == 0
    metrics = json.loads(out.read_text())
    assert metrics["duration_s"] == pytest.approx(scenario.duration_s)
    assert [w["start_s"] for w in metrics["windows"]] == [first["at_s"], second["at_s"]]
