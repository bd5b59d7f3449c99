"""IAC.load_state_dict and its rivals' refuse corrupt or hostile states by entry, and change nothing when they do."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from _compare import assert_load_refused, same_state

from curio.intrinsic import IAC, RIAC, UniformInterest

NAN = float("nan")


def _grow(model):
    """Eight updates at kappa 3: three splits, so the tree has inner nodes below the root."""
    g = torch.Generator().manual_seed(1)
    for _ in range(8):
        c = model.sample()
        model.update(c, torch.rand(3, 2, generator=g) + c, float(torch.rand(1, generator=g)))
    return model


def _iac(cls=IAC, seed=0, **kw):
    return cls(torch.zeros(2), torch.ones(2), kappa=3, tau=1, theta=2, seed=seed, **kw)



def _leaf(s) -> dict:
    return next(n for n in s["nodes"] if n["split"] is None and n["samples"])


def _inner(s) -> dict:
    return next(n for n in s["nodes"] if n["split"] is not None and n["id"] > 0)


def _set(path, value):
    def corrupt(s):
        target = s
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return corrupt


def _two_leaves(s):
    leaves = [n for n in s["nodes"] if n["split"] is None]
    leaves[0]["samples"] = [*leaves[0]["samples"], leaves[1]["samples"][0]]


def _swap_leaf_samples(s):
    leaves = [n for n in s["nodes"] if n["split"] is None]
    leaves[0]["samples"], leaves[1]["samples"] = leaves[1]["samples"], leaves[0]["samples"]


def _split_value_out_of_parent(s):
    node = _inner(s)
    node["split"][1] = float(node["high"][node["split"][0]]) + 0.1


_CORRUPTIONS = [
    ("outcome_dim str", _set(["outcome_dim"], "x"), "outcome_dim"),
    ("outcome_dim mismatch", _set(["outcome_dim"], 7), "outcome_dim"),
    ("last_sample_random str", _set(["last_sample_random"], "maybe"), "last_sample_random"),
    ("options kappa 1", lambda s: s["options"].__setitem__("kappa", 1), r"options are invalid: kappa"),
    ("options unknown", lambda s: s["options"].__setitem__("bogus", 1), "malformed entries"),
    ("options not a dict", _set(["options"], [1]), "options must be a dict"),
    ("n_candidates huge", lambda s: s["options"].__setitem__("n_candidates", 10**12), "n_candidates"),
    ("box NaN", lambda s: s["low"].fill_(NAN), "box is invalid: low must be finite"),
    ("no nodes", lambda s: s.pop("nodes"), "malformed entries: 'nodes'"),
    ("generator state garbage", _set(["generator_state"], torch.zeros(3, dtype=torch.uint8)), "malformed entries"),
    ("commands str", _set(["commands"], "x"), "commands must be a real tensor"),
    ("commands NaN", lambda s: s["commands"][0].fill_(NAN), "non-finite commands"),
    ("commands out of box", lambda s: s["commands"].add_(5), r"commands\[0\] .* outside the box"),
    ("one command less", lambda s: s.__setitem__("commands", s["commands"][:-1]), "inconsistent numbers"),
    ("negative error", lambda s: s["errors"].__setitem__(0, -1.0), r"errors\[0\]"),
    ("str error", lambda s: s["errors"].__setitem__(0, "0.1"), r"errors\[0\]"),
    ("NaN outcome", lambda s: s["outcomes"][0].fill_(NAN), r"outcomes\[0\] must be finite"),
    ("outcome of other k", lambda s: s["outcomes"].__setitem__(1, torch.zeros(3, 5)), r"outcomes\[1\] has k=5"),
    ("outcome not a tensor", lambda s: s["outcomes"].__setitem__(0, [1.0]), r"outcomes\[0\] must be a non-empty"),
    ("node not a dict", lambda s: s["nodes"].__setitem__(1, 3), r"nodes\[1\] must be a dict"),
    ("node entry missing", lambda s: s["nodes"][1].pop("lp"), r"nodes\[1\] lacks the entries \['lp'\]"),
    ("node id shuffled", lambda s: s["nodes"][1].__setitem__("id", 2), r"nodes\[1\]\.id must be 1"),
    ("parent 99", lambda s: s["nodes"][1].__setitem__("parent", 99), r"nodes\[1\]\.parent"),
    ("parent wrong", lambda s: s["nodes"][3].__setitem__("parent", 2), r"nodes\[3\]\.parent must be 1 \(nodes\[1\]\.split names it\)"),
    ("root with a parent", lambda s: s["nodes"][0].__setitem__("parent", 0), r"nodes\[0\]\.parent must be None"),
    ("NaN node low", lambda s: s["nodes"][1]["low"].fill_(NAN), r"nodes\[1\]\.low must be a finite"),
    ("node high moved", lambda s: s["nodes"][1]["high"].add_(0.01), r"nodes\[1\]\.low and high"),
    ("root smaller than the box", lambda s: s["nodes"][0]["high"].fill_(0.9), r"nodes\[0\] \(the root\)"),
    ("negative node errors", lambda s: _leaf(s).__setitem__("errors", [-5.0] * len(_leaf(s)["errors"])),
     r"nodes\[\d+\]\.errors must be a list of finite numbers >= 0"),
    ("NaN lp", lambda s: _leaf(s)["lp"].__setitem__(-1, NAN), r"nodes\[\d+\]\.lp must be a list of finite"),
    ("lp shorter than errors", lambda s: _leaf(s)["lp"].pop(), r"nodes\[\d+\]\.lp must hold one"),
    ("NaN split value", lambda s: s["nodes"][0]["split"].__setitem__(1, NAN), r"nodes\[0\]\.split value must be finite"),
    ("split value outside its node", _split_value_out_of_parent, r"nodes\[\d+\]\.split value .* within the node"),
    ("split dim 5", lambda s: s["nodes"][0]["split"].__setitem__(0, 5), r"nodes\[0\]\.split dim"),
    ("split cycle", lambda s: s["nodes"][1]["split"].__setitem__(2, 1), r"nodes\[1\]\.split children"),
    ("split to root", lambda s: _inner(s)["split"].__setitem__(2, 0), r"nodes\[\d+\]\.split children"),
    ("split garbage", lambda s: s["nodes"][0].__setitem__("split", [0, "x", 1, 2]), r"nodes\[0\]\.split must be"),
    ("cuts garbage", lambda s: s["nodes"][1].__setitem__("cuts", [[0, "x", "left"]]), r"nodes\[1\]\.cuts must be"),
    ("cuts wrong", lambda s: s["nodes"][1]["cuts"][0].__setitem__(2, "right"), r"nodes\[1\]\.cuts must be nodes\[0\]"),
    ("sample id 7 of 8 twice", lambda s: s["nodes"][0]["samples"].append(s["nodes"][0]["samples"][0]),
     r"nodes\[0\]\.samples holds a sample id twice"),
    ("sample id out of range", lambda s: _leaf(s)["samples"].append(99), "malformed region tree"),
    ("one sample in two leaves", _two_leaves, r"sample \d+ is held by two leaves"),
    ("a sample taken from its leaf", lambda s: _leaf(s)["samples"].pop(), r"nodes\[1\]\.samples must all be held by its children 3 and 4"),
    ("leaves' samples swapped", _swap_leaf_samples, r"sample 0 is held by nodes\[3\], but its command commands\[0\] lies in region 4"),
    ("inner node's samples not its children's", lambda s: s["nodes"][1]["samples"].append(1),
     r"nodes\[1\]\.samples must all be held"),
    ("events ids 500 / -3", lambda s: s["events"].__setitem__(0, {**s["events"][0], "left": 500, "right": -3}),
     r"events\[0\] must name the children"),
    ("event missing", lambda s: s["events"].pop(), r"events must hold one event per split"),
    ("event value other", lambda s: s["events"][0].__setitem__("value", 0.5), r"events\[0\] must be the split of nodes\[0\]"),
    ("event indices wrong", lambda s: s["events"][0].__setitem__("left_indices", [0]), r"events\[0\]\.left_indices"),
    ("event indices swapped", lambda s: s["events"][0].update(left_indices=s["events"][0]["right_indices"],
                                                              right_indices=s["events"][0]["left_indices"]),
     r"events\[0\]\.left_indices must be the positions"),
    ("events not a list", _set(["events"], None), "events must be a list"),
]


@pytest.fixture(scope="module")
def grown():
    return _grow(_iac())


@pytest.mark.parametrize(("what", "corrupt", "match"), _CORRUPTIONS, ids=[c[0] for c in _CORRUPTIONS])
def test_a_corrupt_state_is_refused_by_entry_and_leaves_the_model_as_it_was(grown, what, corrupt, match):
    good = grown.state_dict()
    assert len(grown.events) == 3 and len(good["nodes"]) == 7
    state = copy.deepcopy(good)
    corrupt(state)
    for target in (_iac(seed=5), _grow(_iac(seed=7))):  # an empty model and one with its own tree
        assert_load_refused(target, state, match, what)
    fresh = _iac(seed=9)
    fresh.load_state_dict(good)  # the uncorrupted state loads: each refusal is the corruption's
    assert same_state(fresh.state_dict(), good)


def test_the_real_state_round_trips_and_continues_identically(grown):
    twin = _iac(seed=3)
    twin.load_state_dict(grown.state_dict())
    a, b = copy.deepcopy(grown), twin
    for _ in range(10):
        ca, cb = a.sample(), b.sample()
        assert torch.equal(ca, cb)
        assert a.update(ca, ca.repeat(2, 1), 0.5) == b.update(cb, cb.repeat(2, 1), 0.5)
    assert same_state(a.state_dict(), b.state_dict())


def test_a_leaf_over_kappa_with_distinct_commands_is_refused():
    model = _iac()
    for x in (0.1, 0.5, 0.9):
        model.update(torch.tensor([x, x]), torch.ones(2, 2), 0.1)
    state = model.state_dict()
    assert len(state["nodes"]) == 1
    state["options"]["kappa"] = 2  # the root holds 3 distinct commands: kappa 2 would have split it
    target = _iac(seed=1)
    before = target.state_dict()
    with pytest.raises(ValueError, match=r"nodes\[0\] is a leaf with 3 samples of distinct commands, more than options.kappa=2"):
        target.load_state_dict(state)
    assert same_state(target.state_dict(), before)
    same = _iac()
    for _ in range(4):  # equal commands cannot be split: a leaf over kappa is then what update leaves
        same.update(torch.tensor([0.5, 0.5]), torch.ones(2, 2), 0.1)
    target.load_state_dict(same.state_dict())
    assert target.n_samples == 4 and len(target.regions) == 1


def test_n_candidates_has_a_named_upper_bound():
    with pytest.raises(ValueError, match=r"n_candidates must be an int in \[1, 10000000\]"):
        IAC(torch.zeros(2), torch.ones(2), kappa=3, tau=1, theta=1, n_candidates=10**12)
    assert IAC(torch.zeros(2), torch.ones(2), kappa=3, tau=1, theta=1, n_candidates=10**7).options.n_candidates == 10**7


def test_riac_bad_extra_options_change_nothing():
    good = _grow(_iac(RIAC)).state_dict()
    state = copy.deepcopy(good)
    state["extra_options"] = {"absolute": "yes"}
    target = _iac(RIAC, seed=4, absolute=False)
    before = target.state_dict()
    with pytest.raises(ValueError, match="extra_options.absolute must be a bool"):
        target.load_state_dict(state)
    assert same_state(target.state_dict(), before) and target.n_samples == 0 and target.absolute is False
    state = copy.deepcopy(good)
    state["nodes"][1]["lp"][0] = math.inf  # a tree fault after good extra options: still nothing changes
    with pytest.raises(ValueError, match=r"nodes\[1\]\.lp"):
        target.load_state_dict(state)
    assert same_state(target.state_dict(), before) and target.absolute is False
    target.load_state_dict(good)
    assert same_state(target.state_dict(), good) and target.absolute is True


def _uniform(partition=True, seed=0):
    kw = {"kappa": 3} if partition else {}
    return UniformInterest(torch.zeros(2), torch.ones(2), seed=seed, partition=partition, **kw)


@pytest.mark.parametrize(
    ("corrupt", "match"),
    [
        (lambda s: s.__setitem__("extra_options", {"partition": False}), "partition is False .* options.kappa is 3"),
        (lambda s: s["options"].__setitem__("epsilon", 0.3), "epsilon must be 1.0"),
        (lambda s: s["options"].__setitem__("histories", "own"), "histories must be 'inherit'"),
        (lambda s: s.__setitem__("extra_options", {"partition": 1}), "partition must be a bool"),
    ],
)
def test_uniform_states_must_hold_options_a_uniform_model_holds(corrupt, match):
    good = _grow(_uniform()).state_dict()
    assert len(good["nodes"]) > 1
    state = copy.deepcopy(good)
    corrupt(state)
    target = _uniform(partition=False, seed=2)
    assert_load_refused(target, state, match)
    assert target.partition is False
    target.load_state_dict(good)
    assert same_state(target.state_dict(), good) and target.partition is True


def test_uniform_without_partition_loads_into_a_partitioned_one_and_never_splits():
    flat = _grow(_uniform(partition=False))
    state = flat.state_dict()
    target = _uniform(partition=True, seed=2)  # as RegionLearner's scratch check builds it
    target.load_state_dict(state)
    assert target.partition is False and same_state(target.state_dict(), state)
    _grow(target)
    assert len(target.regions) == 1


def test_a_state_of_another_dimension_is_refused_and_changes_nothing():
    import torch

    from curio.intrinsic import IAC

    two = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)
    three = IAC(torch.zeros(3), torch.ones(3), kappa=4, tau=1, theta=2, seed=0)
    for _ in range(6):
        three.update(three.sample(), outcome=torch.randn(4, 2), error=0.1)
    before = two.state_dict()
    with pytest.raises(ValueError, match="3-dimensional command box, this one's is 2-dimensional"):
        two.load_state_dict(three.state_dict())
    after = two.state_dict()
    assert torch.equal(after["low"], before["low"]) and len(after["errors"]) == len(before["errors"]) == 0
