"""The fault-injection FMU of tests/fmus/fault: where its sources are and its fault modes."""

from pathlib import Path

#: The fault-injection FMU's model folder (tests/fmus/fault: model.toml, model.c, README.md).
FAULT_DIR = Path(__file__).parent / "fmus" / "fault"
#: Its fault modes, as the value of its parameter ``fault``.
FAULTS = {"none": 0, "error": 1, "discard": 2, "nan": 3, "segfault": 4, "abort": 5, "hang": 6, "exit": 7}
