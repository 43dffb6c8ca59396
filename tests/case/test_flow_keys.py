"""Each flow model's own case keys, and the values renamed from "paper"."""

from __future__ import annotations

import logging
import tomllib
from pathlib import Path

import pytest

from coupler.case.config import (
    RESOLVED_HEADER,
    CaseError,
    case_from_dict,
    case_to_dict,
    case_to_toml,
    load_case,
    unused_keys,
)
from coupler.case.flow_keys import MODEL_KEYS, model_of_key
from coupler.case.schema import VALUE_NAMES, Flow
from coupler.pipeline import stage_hash
from coupler.resources import bundled_cases

ROOT = Path(__file__).resolve().parents[2]
SMOKE_SW = ROOT / "cases" / "smoke-sw.toml"
STAGES = ("geometry", "flow", "dem", "post")


def _keys(case: object) -> dict[str, str]:
    return {st: stage_hash(case, st) for st in STAGES}  # type: ignore[arg-type]


@pytest.mark.parametrize("name", sorted(bundled_cases()))
def test_bundled_cases_list_only_their_models_keys(name: str) -> None:
    path = bundled_cases()[name]
    case = load_case(path)
    assert unused_keys(case) == []
    own = MODEL_KEYS[case.flow.model]
    listed = case_to_dict(case)
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    for section in ("flow", "mesh"):
        for values in (listed[section], raw.get(section, {})):
            foreign = [k for k in values if model_of_key(section, k) and k not in own.of(section)]
            assert not foreign, f"{name}: {section} keys of other models: {foreign}"
    # the case files use the new names
    for dotted, names in VALUE_NAMES.items():
        section, key = dotted.split(".")
        assert raw.get(section, {}).get(key) not in names, f"{name}: {dotted} by its old name"


def test_model_keys_are_fields_of_the_schema() -> None:
    from dataclasses import fields

    from coupler.case.schema import Mesh

    names = {"flow": {f.name for f in fields(Flow)}, "mesh": {f.name for f in fields(Mesh)}}
    for keys in MODEL_KEYS.values():
        assert set(keys.flow) <= names["flow"] and set(keys.mesh) <= names["mesh"]
    # rans3d reads the shallow-water controls for the solve that places its lid.
    assert model_of_key("flow", "courant") == ("rans3d", "shallow-water")
    assert model_of_key("flow", "lid_3d") == ("rans3d",)
    assert model_of_key("flow", "tolerance") == ("depth-averaged", "rans3d")
    assert model_of_key("flow", "kappa") == ()


def test_a_key_of_another_model_is_refused_naming_its_model() -> None:
    with pytest.raises(CaseError, match=r"flow\.courant = 1\.0: a key of the rans3d and "
                                        r"shallow-water flow model, not of depth-averaged") as err:
        case_from_dict({"flow": {"courant": 1.0}})
    assert "\n" not in str(err.value)
    with pytest.raises(CaseError, match=r"mesh\.layers_3d = 12: a key of the rans3d"):
        case_from_dict({"flow": {"model": "shallow-water"}, "mesh": {"layers_3d": 12}})
    with pytest.raises(CaseError, match=r"flow\.tolerance .*depth-averaged and rans3d"):
        case_from_dict({"flow": {"model": "shallow-water", "tolerance": 1e-4}})


def test_a_key_of_another_model_at_its_default_is_ignored() -> None:
    # Case files written before the rule list every model's keys at their defaults.
    case = case_from_dict({"flow": {"courant": 0.5, "ks_over_d": 2.0},
                           "mesh": {"layers_3d": 10}})
    assert case == case_from_dict({})
    assert "courant" not in case_to_dict(case)["flow"]


def test_switching_the_model_with_set_drops_the_old_models_keys() -> None:
    base = load_case(SMOKE_SW)
    assert base.flow.courant == 1.0
    rans = load_case(SMOKE_SW, ["flow.model=rans3d"])
    # rans3d shares the shallow-water controls (for the solve of its lid): they stay
    assert rans.flow.model == "rans3d" and rans.flow.courant == 1.0
    assert rans.mesh.layers_3d == 10
    assert load_case(SMOKE_SW, ["flow.model=rans3d", "mesh.layers_3d=12"]).mesh.layers_3d == 12
    with pytest.raises(CaseError, match="shallow-water"):
        load_case(SMOKE_SW, ["flow.model=depth-averaged", "flow.courant=0.7"])
    # and back: the shallow-water keys take their defaults, or what --set gives
    da = load_case(SMOKE_SW, ["flow.model=depth-averaged"])
    assert load_case(SMOKE_SW, ["flow.model=shallow-water"]) == base
    assert da.flow.model == "depth-averaged" and da.flow.courant == Flow.courant


def test_a_resolved_case_by_older_code_loads_with_every_models_keys(tmp_path: Path) -> None:
    base = load_case(SMOKE_SW)
    old = case_to_toml(base).replace("[flow]\n", "[flow]\nmax_iterations = 500\n"
                                     "ks_over_d = 3.0\n").replace("[mesh]\n",
                                                                  "[mesh]\nlayers_3d = 14\n")
    assert old.startswith(RESOLVED_HEADER)
    (tmp_path / "case.toml").write_text(old.replace('"lid-at-hop-height"', '"paper"'))
    again = load_case(tmp_path / "case.toml")
    assert again == base and _keys(again) == _keys(base)
    # a case file a user wrote is held to the rule
    (tmp_path / "user.toml").write_text(old.split("\n", 1)[1])
    with pytest.raises(CaseError, match="max_iterations"):
        load_case(tmp_path / "user.toml")


@pytest.mark.parametrize(("dotted", "new"), [("dem.mode", "lid-at-hop-height"),
                                            ("erosion.method", "eq30"),
                                            ("flow.secondary_flow", "eq10-surface-slope")])
def test_old_names_are_read_with_one_warning(dotted: str, new: str, tmp_path: Path,
                                             caplog: pytest.LogCaptureFixture) -> None:
    section, key = dotted.split(".")
    (tmp_path / "old.toml").write_text(f'[{section}]\n{key} = "paper"\n')
    (tmp_path / "new.toml").write_text(f'[{section}]\n{key} = "{new}"\n')
    with caplog.at_level(logging.WARNING, logger="coupler.case.config"):
        old_case = load_case(tmp_path / "old.toml")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and f'{dotted} = "paper" is deprecated' in lines[0]
    assert f'"{new}"' in lines[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="coupler.case.config"):
        new_case = load_case(tmp_path / "new.toml")
        by_set = load_case(tmp_path / "new.toml", [f"{dotted}=paper"])
    assert [r.getMessage().split(": ", 1)[0] for r in caplog.records] == ["--set"]
    # the same case, the same stage keys, written by its new name
    assert old_case == new_case == by_set
    assert _keys(old_case) == _keys(new_case)
    assert f'{key} = "{new}"' in case_to_toml(new_case)
    assert "paper" not in case_to_toml(new_case).replace("paper's", "")


def test_a_bad_value_lists_the_new_names() -> None:
    with pytest.raises(CaseError, match=r"allowed: lid-at-hop-height \| free"):
        case_from_dict({"dem": {"mode": "lid"}})
