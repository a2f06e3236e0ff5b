"""C sources of the project's FMUs, one folder per physical subsystem (built by :mod:`cosim.fmu_build`).

Each model folder holds ``model.toml`` (the variables, described once), ``model.c`` (the model
callbacks), a ``README.md`` with the equations and, where there is one, a reference result.
``common/`` holds the FMI 2.0 and FMI 3.0 Co-Simulation boilerplate shared by all models and
``include/`` the FMI standard headers.
"""

from __future__ import annotations

from pathlib import Path

FMUS_DIR = Path(__file__).parent


def models(root: Path | None = None) -> list[str]:
    """The model folders (those holding a ``model.toml``) under ``root`` (default: this package), sorted."""
    root = FMUS_DIR if root is None else Path(root)
    return sorted(p.name for p in root.iterdir() if (p / "model.toml").is_file())
