"""Issue #20 item 5: every duration and limit in every config has an upper bound a real rig
could need, as well as a lower one; the code refuses what lies outside, naming the field, and
docs/config/*.md print the same ranges (one table per config)."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import typing
from pathlib import Path

import pytest

from xrm_teleop.config import check_limits, from_mapping
from xrm_teleop.errors import ConfigError
from xrm_teleop.limits import LIMITS, Limit

ROOT = Path(__file__).resolve().parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location(
        "config_limits", ROOT / "scripts" / "config_limits.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GEN = _generator()


def reachable() -> dict[str, type]:
    """Every config class the files and options fill, by name (the names must be unique)."""
    found: dict[str, type] = {}
    todo = list(GEN.roots())
    while todo:
        cls = todo.pop()
        if cls.__name__ in found:
            assert found[cls.__name__] is cls, f"two config classes named {cls.__name__}"
            continue
        found[cls.__name__] = cls
        todo += [sub for _, sub in GEN.nested_classes(cls)]
    return found


CLASSES = reachable()
FIELDS = [
    (name, field) for name, cls in sorted(CLASSES.items()) for field in GEN.number_fields(cls)
]


def test_every_number_of_every_config_has_a_range():
    missing = [f"{c}.{f}" for c, f in FIELDS if f not in LIMITS.get(c, {})]
    assert not missing, f"give these a range in xrm_teleop/limits.py: {missing}"
    stale = [
        f"{c}.{f}"
        for c, fields in LIMITS.items()
        for f in fields
        if c not in CLASSES or f not in GEN.number_fields(CLASSES[c])
    ]
    assert not stale, f"xrm_teleop/limits.py names fields that do not exist: {stale}"


def _instance(cls: type):
    """``cls()`` with its defaults; a field without one gets its type's first value."""
    hints = typing.get_type_hints(cls)
    needed = {}
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            args = typing.get_args(hints[f.name])
            needed[f.name] = args[0] if args else hints[f.name]()
    return cls(**needed)


def test_every_default_is_within_its_range():
    for cls in CLASSES.values():
        check_limits(_instance(cls))  # the paper's values, and every default, are allowed


def _outside(limit: Limit, default, above: bool):
    """A value just beyond the range's top (or bottom), of the field's own type."""
    end = limit.hi if above else limit.lo
    open_end = limit.hi_open if above else limit.lo_open
    if isinstance(default, int) and not isinstance(default, bool) and float(end).is_integer():
        bad = int(end) if open_end else int(end) + (1 if above else -1)
    else:
        step = max(abs(end), 1.0) * 1e-9
        bad = float(end) if open_end else float(end) + (step if above else -step)
    assert not limit.admits(bad)
    return bad


def _with(value, bad):
    """``value`` (a number, tuple, list or table of them) with every number set to ``bad``."""
    if isinstance(value, (tuple, list)):
        return type(value)(_with(v, bad) for v in value) if value else type(value)([bad])
    if isinstance(value, dict):
        return {k: _with(v, bad) for k, v in value.items()} if value else {1: bad}
    return bad


def _sample(cls: type, field: str):
    default = getattr(_instance(cls), field)
    if default is None:  # an optional number: judge by its type
        hint = typing.get_type_hints(cls)[field]
        return 0 if int in typing.get_args(hint) else 0.0
    return default


@pytest.mark.parametrize(("cls_name", "field"), FIELDS, ids=lambda v: str(v))
@pytest.mark.parametrize("above", [True, False], ids=["above", "below"])
def test_a_number_beyond_its_range_is_refused_naming_the_field(cls_name, field, above):
    cls = CLASSES[cls_name]
    limit = LIMITS[cls_name][field]
    default = _sample(cls, field)
    one = default[0] if isinstance(default, (tuple, list)) and default else default
    if isinstance(one, dict):
        one = next(iter(one.values()), 0.0)
    bad = _outside(limit, one if not isinstance(one, (tuple, list, dict)) else 0.0, above)
    if not math.isfinite(bad):
        pytest.skip("an infinite bound")
    base = _instance(cls)
    obj = dataclasses.replace(base, **{field: _with(getattr(base, field) or default, bad)})
    with pytest.raises(ConfigError, match=rf"(^|\.){field}(\[|\.|:)"):
        check_limits(obj)


RIG_ATTACKS = {  # issue #20 item 5, as written: each once accepted
    "[di149]\nstale_s = 1e9\n": r"di149\.stale_s: 1000000000 is out of range: 0 < x <= 1 s",
    "[sleeve]\nhello_timeout_s = 1e9\n": r"sleeve\.hello_timeout_s: .* <= 30 s",
    "[arm]\nreset_timeout_s = 1e12\n": r"arm\.reset_timeout_s: .* <= 60 s",
    "[arm]\nlost_after_ticks = 1000000\n": r"arm\.lost_after_ticks: 1000000 .* <= 20 ticks",
    "[keyboard]\nfirst_hold_s = 600\n": r"keyboard\.first_hold_s: .* <= 2 s",
    "[rumble]\nduration_ms = 3600000\n": r"rumble\.duration_ms: .* <= 2000 ms",
    "[arm.wrist]\nid = 9999\n": r"arm\.wrist\.id",
}


@pytest.mark.parametrize("text", RIG_ATTACKS)
def test_huge_finite_rig_settings_are_refused_when_the_file_is_read(tmp_path, text):
    from xrm_teleop.devices.rig import load_rig

    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    with pytest.raises(ConfigError, match=RIG_ATTACKS[text]) as refused:
        load_rig(rig)
    assert str(rig) in str(refused.value)


PROTOCOL_ATTACKS = {
    "[[tasks]]\nkind = 'training'\nduration_s = 1e9\n": r"tasks\[0\]\.duration_s",
    "[learner]\ngamma = 0.9999\n": r"learner\.gamma: .* <= 0\.999",
    "[arm]\ngravity = 1e6\n": r"arm\.gravity",
    "[tactor_rules.reactive.shoulder]\nmin_on_s = 1e9\n": (
        r"tactor_rules\.reactive\.shoulder\.min_on_s"
    ),
    "[actuator]\ndelay_s = [0, 0, 0, 1e9]\n": r"actuator\.delay_s\[3\]",
    "[servo]\nthermal_time_constant_s = 1e30\n": r"servo\.thermal_time_constant_s",
}


@pytest.mark.parametrize("text", PROTOCOL_ATTACKS)
def test_huge_finite_protocol_settings_are_refused_at_load(tmp_path, text):
    from xrm_teleop.experiment.protocol import load_protocol

    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=PROTOCOL_ATTACKS[text]):
        load_protocol(path)


def test_a_protocol_changed_in_code_is_held_to_the_same_ranges():
    from xrm_teleop.experiment.protocol import load_protocol

    proto = load_protocol(None)
    bad = dataclasses.replace(proto, learner=dataclasses.replace(proto.learner, gamma=0.99999))
    with pytest.raises(ConfigError, match=r"learner\.gamma"):
        bad.validate()


def test_a_device_config_built_in_code_checks_its_ranges():
    from xrm_teleop.devices.inputs.di149 import Di149Config

    with pytest.raises(ConfigError, match=r"stale_s: 1e\+12 is out of range"):
        Di149Config(stale_s=1e12).validate()
    assert from_mapping(Di149Config, {"stale_s": 1.0}).stale_s == 1.0  # the bound itself


def test_the_docs_tables_are_the_ones_the_code_enforces():
    stale = [page for page in GEN.PAGES if GEN.rendered(GEN.DOCS / page) != (
        GEN.DOCS / page).read_text(encoding="utf-8")]  # fmt: skip
    assert not stale, f"run `python scripts/config_limits.py --write`: {stale} are out of date"


def test_the_docs_show_every_bounded_field_and_option():
    text = "".join((GEN.DOCS / page).read_text(encoding="utf-8") for page in GEN.PAGES)
    for cls_name, field in FIELDS:
        assert f"| `{field}` |" in text, f"{cls_name}.{field}"
    assert "| `--timeout` |  | > 0 | 10 | seconds |" in text  # devices: was 1e9 accepted
