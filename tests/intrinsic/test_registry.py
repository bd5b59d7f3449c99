"""Interest models as specs: the parser, the canonical form, the registry and the experiment's older names."""

from __future__ import annotations

import functools

import pytest

from curio.experiments import (
    ALIASES,
    ALL_METHODS,
    FLOOR_METHODS,
    IAC_FAMILY,
    check_methods,
    describe_methods,
    method_options,
    method_spec,
    method_tags,
)
from curio.intrinsic import (
    IAC,
    Option,
    UniformInterest,
    canonical_spec,
    interest_entry,
    interest_from_spec,
    parse_spec,
    register,
    register_preset,
    registered_names,
    resolve_spec,
    unregister,
)


def test_specs_written_differently_have_one_canonical_form() -> None:
    assert canonical_spec("iac( floor = 0.01 ,pick=spread)") == canonical_spec("iac(pick=spread, floor=1e-2)") \
        == "iac(floor=0.01, pick=spread)"
    assert canonical_spec("iac(pick=random, young=zero, floor=none)") == canonical_spec("iac()") == "iac"
    assert canonical_spec("iac_esf") == "iac(floor=0.01, histories=own, pick=spread, split=errors)"
    assert canonical_spec("iac_esf(floor=0.02)") == "iac(floor=0.02, histories=own, pick=spread, split=errors)"
    assert canonical_spec("iac(floor=0)") == "iac(floor=0.0)"  # a floor of 0 is not the default (no floor)
    assert canonical_spec("riac(absolute=false)") == "riac(absolute=false)"
    assert parse_spec("uniform(partition=iac)").options == (("partition", "iac"),)
    assert canonical_spec("uniform(partition=none)") == "uniform"


@pytest.mark.parametrize("spec, match", [
    ("greedy", r"no interest model is named 'greedy'; the names are iac, riac, error_max, uniform, oracle"),
    ("iac(kappa=3)", r"'iac' has no option 'kappa'; its options are histories, pick, young, split, floor, progress"),
    ("iac(pick=far)", r"option pick of 'iac' takes random\|spread, got far"),
    ("iac(floor=2)", r"option floor of 'iac' takes none\|a number in \[0.0, 1.0\], got 2"),
    ("riac(absolute=1)", r"option absolute of 'riac' takes true\|false, got 1"),
    ("iac(floor=)", r"expected a value \(a word or a number\) after 'floor=', got '\)'"),
    ("iac(floor=0.01", r"expected ',' or '\)' after '0.01', got the end of the spec"),
    ("iac(floor=0.01, floor=0.02)", r"sets 'floor' twice"),
    ("iac floor", r"expected '\(' after 'iac', got 'floor'"),
    ("__import__('os')", r"unexpected character \"'\" at position 11"),
    ("_iac", r"must start with a model's name"),
    ("iac(pick=spread); rm", r"unexpected character ';'"),
    ("IAC", r"must start with a model's name, a lower-case word"),
])
def test_a_bad_spec_is_refused_naming_what_is_wrong_and_what_is_accepted(spec: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        interest_from_spec(spec)


def test_a_spec_builds_the_interest_model_it_names() -> None:
    assert interest_from_spec("iac") is IAC
    built = interest_from_spec("iac(split=errors, floor=0.01, pick=spread, histories=own)")
    assert built.func is IAC and built.keywords == {"split": "errors", "floor": 0.01, "pick": "spread", "histories": "own"}
    uniform = interest_from_spec("uniform(partition=iac)")
    assert uniform.func is UniformInterest and uniform.keywords == {"partition": True}
    with pytest.raises(ValueError, match="split=errors needs partition=iac"):
        interest_from_spec("uniform(split=errors)")
    with pytest.raises(ValueError, match="oracle needs a worth"):
        interest_from_spec("oracle")


def test_the_older_names_read_as_specs_and_their_families_come_from_tags_and_options() -> None:
    assert ALL_METHODS == tuple(ALIASES) and len(set(map(method_spec, ALL_METHODS))) == len(ALL_METHODS)
    assert method_spec("active") == "iac" and method_spec("random_regions") == "uniform(partition=iac)"
    assert method_spec("active_own_spread_esplit_floor") == canonical_spec("iac_esf")
    assert IAC_FAMILY == tuple(m for m in ALL_METHODS if interest_entry(method_spec(m)).name == "iac")
    assert FLOOR_METHODS == tuple(m for m in ALL_METHODS if "floor=" in method_spec(m))
    assert "iac" in interest_entry("iac_esf").tags and "baseline" in interest_entry("uniform").tags
    assert "iac" in method_tags("iac(pick=spread)") and "iac" not in method_tags("riac")
    assert method_options("iac_esf(floor=0.02)")["floor"] == 0.02 and method_options("random") == {}


def test_a_list_of_methods_is_checked_once_and_refuses_the_same_model_twice() -> None:
    assert check_methods(["active", "uniform(partition=iac)", "iac_esf(floor=0.02)"]) == (
        "active", "uniform(partition=iac)", "iac_esf(floor=0.02)")
    with pytest.raises(ValueError, match="methods 'random_regions' and 'uniform\\(partition=iac\\)' are the same"):
        check_methods(["random_regions", "uniform(partition=iac)"])
    for bad in ([], "iac", None):
        with pytest.raises(ValueError, match="methods must be a non-empty list of specs"):
            check_methods(bad)
    with pytest.raises(ValueError, match="no interest model is named 'ghost'"):
        check_methods(["iac", "ghost"])


def test_the_listing_holds_every_name_with_its_description_once() -> None:
    text = describe_methods()
    for name in registered_names():
        assert f"  {name} " in text
    for name in ("iac", "riac", "error_max", "uniform", "oracle"):
        assert text.count(interest_entry(name).description) == 1
    assert all(f"  {old:<34} = {spec}" in text for old, spec in ALIASES.items())


def test_a_user_registers_a_model_and_a_preset_and_can_remove_them() -> None:
    build = lambda options, context: functools.partial(UniformInterest, partition=options["regions"])
    register("coin_flip", build, options={"regions": Option(False, words=(True, False))},
             description="uniform choice, with or without regions", tags=("baseline",))
    try:
        assert interest_from_spec("coin_flip(regions=true)").keywords == {"partition": True}
        register_preset("coin_regions", "coin_flip(regions=true)", "coin flips with regions")
        assert canonical_spec("coin_regions") == "coin_flip(regions=true)"
        with pytest.raises(ValueError, match="already registered"):
            register("coin_flip", build, description="again")
        with pytest.raises(ValueError, match="not among the values it accepts"):
            register("coin_bad", build, options={"regions": Option(3, words=(True,))}, description="bad default")
        with pytest.raises(ValueError, match="description must be one non-empty line"):
            register("coin_bad", build, description="two\nlines")
    finally:
        unregister("coin_flip")
    assert "coin_flip" not in registered_names() and "coin_regions" not in registered_names()
    with pytest.raises(ValueError, match="no interest model or preset is named 'coin_flip'"):
        unregister("coin_flip")
    assert resolve_spec("iac").name == "iac"
