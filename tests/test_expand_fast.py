"""The expansion's scenario builder (studies/spec.py ``_Builder``) against the general
path (``_apply`` and ``json.dumps(config_to_flat(cfg), sort_keys=True)`` for every
scenario) on random studies: the same scenarios, ids, names, configs and JSON, in the
same order, and the same errors."""

from __future__ import annotations

import random

import pytest

from fptmpc.engine.config import config_to_flat
from fptmpc.studies import spec as S
from fptmpc.studies.spec import StudyError, parse_study

#: axes with a few valid values each (top level, groups, plant parameters, choices)
AXES = {
    "controller.A": [-3.0, -1.0, -0.3, -0.5],
    "controller.Lambda": [0.5, 1.0, 2.0],
    "cost.A_x": [0.05, 0.1, 0.2],
    "cost.alpha_x": [2.0, 6.0],
    "T": [0.2, 0.3],
    "N": [6, 8],
    "exact.params.k": [1.0, 2.0, 0.5],
    "approximate.params.m": [0.9, 1.1],
    "bound_x": [100.0, 50.0],
    "solver.iterations": [50, 100],
    "q0": [0.0, 0.1],
}


def random_study(rng: random.Random) -> str:
    keys = rng.sample(sorted(AXES), rng.randint(1, 4))
    n_zip = rng.randint(0, min(2, len(keys) - 1))
    grid, zipped = keys[n_zip:], keys[:n_zip]
    lines = ['[study]', 'name = "rand"', f"repeats = {rng.choice([1, 1, 2])}",
             "[base]", "T = 0.2", "[grid]"]
    lines += [f'"{k}" = {AXES[k]!r}'.replace("'", '"') for k in grid]
    if zipped:
        n = min(len(AXES[k]) for k in zipped)
        lines.append("[zip]")
        lines += [f'"{k}" = {AXES[k][:n]!r}'.replace("'", '"') for k in zipped]
    if rng.random() < 0.3:
        lines += ["[[scenario]]", 'name = "one"', "[[scenario]]", 'name = "two"',
                  "cost.A_u = 0.002" if "cost.A_u" not in keys else ""]
    if rng.random() < 0.3 and "exact.params.k" not in keys:
        lines += ["[sample]", "n = 3", 'method = "random"', "seed = 4",
                  '"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }']
    return "\n".join(lines) + "\n"


def general(text: str, source: str = "rand.toml") -> list:
    st = parse_study(text, source=source)
    for i in range(max(1, len(st.named))):
        st._builder(i).fast = False
    return st.expand()


@pytest.mark.parametrize("seed", range(12))
def test_builder_gives_the_general_paths_scenarios(seed):
    text = random_study(random.Random(seed))
    fast = parse_study(text, source="rand.toml").expand()
    slow = general(text)
    assert len(fast) == len(slow)
    for a, b in zip(fast, slow, strict=True):
        assert (a.index, a.id, a.name, a.repeat, a.config_json) == \
            (b.index, b.id, b.name, b.repeat, b.config_json)
        assert a.config == b.config and config_to_flat(a.config) == config_to_flat(b.config)


def test_builder_reuses_groups_and_stays_on():
    text = ('[study]\nname = "g"\n[grid]\n"controller.A" = [-3.0, -1.0]\n'
            '"cost.A_x" = [0.05, 0.1, 0.2]\n"T" = [0.2, 0.3]\n')
    st = parse_study(text, source="g.toml")
    sc = st.expand()
    b = st._builder(0)
    assert b.fast and len(b.groups) == 2 + 3  # one object per group and value
    assert [s.config_json for s in sc] == [s.config_json for s in general(text)]
    # a scenario built alone gives the same as the expansion
    assert parse_study(text, source="g.toml").scenario(7) == sc[7]


def test_an_invalid_combination_raises_the_general_paths_error():
    text = ('[study]\nname = "bad"\n[grid]\n"dt_h" = [0.05, 0.0015]\n'
            '"cost.A_x" = [0.05, 0.1]\n')  # dt_h not a multiple of dt in the second
    with pytest.raises(StudyError) as fast:  # scenario 2 reuses a cost group
        parse_study(text, source="bad.toml").expand()
    with pytest.raises(StudyError) as slow:
        general(text, "bad.toml")
    assert str(fast.value) == str(slow.value) and "bad-00002" in str(fast.value)


def test_a_json_difference_turns_the_builder_off(monkeypatch):
    text = ('[study]\nname = "off"\n[grid]\n"controller.A" = [-3.0, -1.0, -0.5]\n'
            '"cost.A_x" = [0.05, 0.1]\n')
    st = parse_study(text, source="off.toml")
    monkeypatch.setattr(S._Builder, "_json", lambda self, cfg: "{}")
    sc = st.expand()
    assert not st._builder(0).fast
    assert [s.config_json for s in sc] == [s.config_json for s in general(text)]


def test_groups_whose_values_never_repeat_are_not_kept():
    text = ('[study]\nname = "s"\n[sample]\nn = 600\nmethod = "random"\nseed = 1\n'
            '"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n')
    st = parse_study(text, source="s.toml")
    sc = st.expand()
    assert len(st._builder(0).groups) <= 257
    assert [s.config_json for s in sc] == [s.config_json for s in general(text, "s.toml")]
