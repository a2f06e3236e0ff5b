"""Components check their own parameters through one hook (cosim.registry.check_params) that the
scenario loader calls without naming any plant: a block type's check_params classmethod and the
checks a project FMU's Python side registers (friction.h's arms, the elastic joints, the DC
motor). A problem is a ScenarioError naming the file and the field."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import cosim.plants as plants    # registers the plant blocks and the project FMUs' checks
from cosim import registry, scenario
from cosim.cbuild import FMUS_DIR
from cosim.errors import ScenarioError

from blocks import Gain

ROOT = Path(__file__).resolve().parent.parent


@registry.register("test_checked_gain")
class CheckedGain(Gain):
    """y = k u, with k > 0 refused by its own hook (the Params dataclass checks only the type)."""

    @classmethod
    def check_params(cls, params, robot=None):
        if params.get("k", 1.0) <= 0:
            raise ValueError(f"k: expected a gain > 0, got {params['k']!r}")
        return {**params, "k": float(params.get("k", 1.0))}


def _scenario(tmp_path: Path, k: float) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(f'''connections = ["src.y -> g.u"]
[simulation]
t_end = 0.01
step = 1e-3
[components.src]
block = "constant"
params = {{ value = [1.0] }}
[components.g]
block = "test_checked_gain"
params = {{ k = {k} }}
''')
    return p


def test_a_block_s_own_check_is_called_by_the_loader(tmp_path):
    with pytest.raises(ScenarioError) as exc:
        scenario.load(_scenario(tmp_path, -2.0))
    assert exc.value.file == str(tmp_path / "s.toml")
    assert exc.value.field == "components.g.params.k"
    assert "expected a gain > 0, got -2.0" in str(exc.value)
    # what the hook returns is what the block is built with
    scn = scenario.load(_scenario(tmp_path, 3))
    assert next(c for c in scn.components if c.name == "g").params["k"] == 3.0


def test_fmu_checks_are_registered_by_the_plants_not_the_loader():
    # the arms that run fmus/common/friction.h, the elastic joints and the DC motor
    assert registry.check_params("fmu", "slotine_li_2link", {"friction": "lugre", "F_c": [1.0, 1.0],
                                                             "sigma0": [1e3, 1e3]})["friction"] == 1
    with pytest.raises(ValueError, match="^F_v: joint 2: "):
        registry.check_params("fmu", "slotine_li_2link", {"F_v": [1.0, -1.0]})
    with pytest.raises(ValueError, match=r"^K: K = \[0.0, 1.0\]: expected finite numbers > 0"):
        registry.check_params("fmu", "flexible_joint", {"K": [0.0, 1.0]})
    with pytest.raises(ValueError, match=r"^L_a: L_a = -1.0: expected finite numbers >= 0"):
        registry.check_params("fmu", "dc_motor", {"L_a": -1.0})
    # a model without checks, and an unknown one, pass through unchanged
    p = {"K": -1.0, "anything": np.nan}
    assert registry.check_params("fmu", "no_such_model", p) is p


def test_the_scenario_loader_names_no_plant():
    """The framework knows no plant: cosim/scenario.py imports nothing of cosim.plants."""
    tree = ast.parse((ROOT / "cosim" / "scenario.py").read_text())
    names = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    names += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not [m for m in names if "plants" in m.split(".")], names


# ---------- every plant's hook, found from what cosim.plants registers ----------

#: the plant block types cosim.plants registers (none has a check of its own: the Params dataclass
#: and the constructor check them)
PLANT_BLOCKS = sorted(n for n, c in registry._REGISTRY.items() if c.__module__.startswith(plants.__name__ + "."))
#: each project FMU that a check of cosim.plants applies to: (robot, params it must refuse, the
#: field named, the message)
FMU_BAD = {
    "dc_motor": (None, {"L_a": -1.0}, "L_a", "expected finite numbers >= 0"),
    "flexible_arm": ("planar3", {"J": [0.1, 0.0, 0.1]}, "J", "expected finite numbers > 0"),
    "flexible_joint": (None, {"B": [1.0, -1.0]}, "B", "expected finite numbers >= 0"),
    "serial_arm": ("puma560", {"F_c": [1.0, 2.0]}, "F_c", "must have 6 entries (one per joint), got 2"),
    "slotine_li_2link": (None, {"friction": "coulomb"}, "friction", "must be one of static, lugre"),
}


def _fmu_scenario(tmp_path: Path, model: str, robot: str | None, params: dict) -> Path:
    p = tmp_path / f"{model}.toml"
    body = ", ".join(f"{k} = {v!r}".replace("'", '"') for k, v in params.items())
    p.write_text(f'[simulation]\nt_end = 0.01\nstep = 1e-3\n[components.p]\nfmu = "{model}"\n'
                 + (f'robot = "{robot}"\n' if robot else "") + f"params = {{ {body} }}\n")
    return p


def test_every_project_fmu_a_plant_checks_has_a_case_here():
    models = sorted(d.name for d in FMUS_DIR.iterdir()
                    if any((d / n).is_file() for n in ("model.toml", "model_template.toml")))
    checked = {m for m in models if any(applies(m) for applies, _ in registry._FMU_CHECKS)}
    assert checked == set(FMU_BAD), checked
    assert {"dc_motor", "flexible_joint", "serial_arm", "slotine_li_2link"} <= set(PLANT_BLOCKS)


@pytest.mark.parametrize("model", sorted(FMU_BAD))
def test_each_project_fmus_check_refuses_through_the_loader_naming_the_field(tmp_path, model):
    robot, bad, field, message = FMU_BAD[model]
    with pytest.raises(ScenarioError) as exc:
        scenario.load(_fmu_scenario(tmp_path, model, robot, bad))
    assert exc.value.file == str(tmp_path / f"{model}.toml")
    assert exc.value.field == f"components.p.params.{field}" and message in str(exc.value)
    # the FMU's defaults pass, unchanged
    assert registry.check_params("fmu", model, {}, robot) == {}


@pytest.mark.parametrize("name", PLANT_BLOCKS)
def test_each_plant_blocks_hook_returns_the_params_it_is_built_with(name):
    cls = registry.get(name)
    robot = "puma560" if name == "serial_arm" else None
    given = {"robot": robot} if robot else {}
    out = registry.check_params("block", name, given, robot)
    assert out == given
    assert cls("p", cls.Params(**out)).outputs     # and the block builds from them
