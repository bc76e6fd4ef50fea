"""Other people's models, ported as they are: the references our plant is checked and timed
against (tests/plant_emulator, ``drillbench perf plant``).  Nothing in the plant imports them."""
