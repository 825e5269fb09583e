"""Study files: parsing, validation messages and expansion (no cluster, no HDF5)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fptmpc.engine.config import ScenarioConfig, config_replace, config_to_flat
from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario
from fptmpc.store.inputs import scenario_id, study_fingerprint
from fptmpc.studies.spec import StudyError, load_study, parse_study

STUDIES = Path(__file__).resolve().parents[1] / "studies"

HEAD = '[study]\nname = "t"\n'


def err(text: str) -> str:
    with pytest.raises(StudyError) as info:
        parse_study(text, source="bad.toml").expand()
    return str(info.value)


# ------------------------------------------------------------------ validation messages


def test_unknown_key_names_file_key_and_closest_path():
    msg = err(HEAD + "[base]\ncost.Ax = 0.1\n")
    assert msg.startswith("bad.toml: [base] cost.Ax: no such scenario field")
    assert "did you mean cost.A_x?" in msg


def test_axis_over_field_that_does_not_exist():
    msg = err(HEAD + '[grid]\n"controler.A" = [-3.0, -0.3]\n')
    assert "bad.toml: [grid] controler.A: no such scenario field" in msg
    assert "did you mean controller.A?" in msg


def test_axis_over_a_group_is_refused_with_a_field_example():
    msg = err(HEAD + "[grid]\ncost = [1, 2]\n")
    assert "bad.toml: [grid] cost: is a group of fields, not a field" in msg
    assert "cost.kind" in msg


def test_wrong_type_says_what_to_write():
    msg = err(HEAD + "[base]\nN = 6.5\n")
    assert msg.startswith("bad.toml: [base] N: expected int, got 6.5")
    assert "whole number" in msg
    msg = err(HEAD + '[grid]\n"cost.A_x" = [0.1, "wide"]\n')
    assert "bad.toml: [grid] cost.A_x: expected float, got 'wide'" in msg


def test_empty_axis():
    msg = err(HEAD + '[grid]\n"cost.A_x" = []\n')
    assert msg == ("bad.toml: [grid] cost.A_x: empty axis; give at least one value or "
                   "remove the axis")


def test_axis_must_be_a_list():
    msg = err(HEAD + '[grid]\n"cost.A_x" = 0.1\n')
    assert "bad.toml: [grid] cost.A_x: an axis is a list of values" in msg


def test_value_out_of_range_reuses_engine_text():
    msg = err(HEAD + '[grid]\n"controller.A" = [-3.0, 0.5]\n')
    assert msg == "bad.toml: [grid] controller.A: must be < 0, got 0.5"
    msg = err(HEAD + '[base]\nsolver.method = "simplex"\n')
    assert msg.startswith("bad.toml: [base] solver.method: must be one of fpt, anderson, "
                          "fpt-scaled, fpt-newton, newton, ipopt")


def test_cross_field_error_names_the_scenario():
    msg = err(HEAD + "[grid]\nT = [1.0, 0.01]\n")
    assert "bad.toml: scenario t-00001 (T=0.01): T: must be >= dt_h" in msg


def test_zip_axes_of_unequal_length():
    msg = err(HEAD + '[zip]\nN = [6, 8]\n"solver.iterations" = [50, 100, 150]\n')
    assert "bad.toml: [zip]: all zipped axes must have the same length" in msg
    assert "N has 2, solver.iterations has 3" in msg


def test_unknown_table_and_study_keys():
    assert "bad.toml: unknown table [grids] (did you mean grid?)" in err(
        HEAD + "[grids]\nN = [6]\n")
    assert "bad.toml: [study] repeat: unknown key (did you mean repeats?)" in err(
        '[study]\nname = "t"\nrepeat = 2\n')
    assert "bad.toml: missing [study] table" in err("[base]\nN = 6\n")
    assert "bad.toml: [study] name: must be a string" in err('[study]\nname = "a b"\n')
    assert "bad.toml: [study] repeats: must be a whole number >= 1, got 0" in err(
        '[study]\nname = "t"\nrepeats = 0\n')


def test_duplicate_values_and_conflicting_axes():
    assert "value 6 appears twice" in err(HEAD + "[grid]\nN = [6, 6]\n")
    assert "bad.toml: [zip] N: also a [grid] axis" in err(
        HEAD + "[grid]\nN = [6, 8]\n[zip]\nN = [6, 8]\n")
    assert "name used twice" in err(
        HEAD + '[[scenario]]\nname = "a"\n[[scenario]]\nname = "a"\n')


def test_toml_syntax_error_and_missing_file(tmp_path):
    assert err("[study\n").startswith("bad.toml: not valid TOML")
    with pytest.raises(StudyError, match="cannot read the study file"):
        load_study(tmp_path / "nope.toml")


def test_no_code_is_evaluated():
    # a string where a number belongs stays a string and is rejected, never evaluated
    msg = err(HEAD + '[base]\nT = "__import__(\'os\').getcwd()"\n')
    assert "bad.toml: [base] T: expected float" in msg


# ---------------------------------------------------------------------------- expansion


def test_grid_zip_repeats_expand_in_order_with_distinct_ids():
    study = parse_study(HEAD + """repeats = 2
[base]
T = 0.5
[grid]
"controller.A" = [-3.0, -0.3]
"cost.A_x" = [0.1, 0.05, 0.02]
[zip]
N = [6, 8]
"solver.iterations" = [50, 80]
""", source="g.toml")
    sc = study.expand()
    assert len(sc) == study.n_scenarios() == 2 * 3 * 2 * 2
    assert study.axes == ["controller.A", "cost.A_x", "N", "solver.iterations"]
    assert [s.index for s in sc] == list(range(len(sc)))
    assert len({s.id for s in sc}) == len(sc)
    # innermost: repeat, then zip, then grid in file order
    first = [(s.config.controller.A, s.config.cost.A_x, s.config.N,
              s.config.solver.iterations, s.repeat) for s in sc[:5]]
    assert first == [(-3.0, 0.1, 6, 50, 0), (-3.0, 0.1, 6, 50, 1), (-3.0, 0.1, 8, 80, 0),
                     (-3.0, 0.1, 8, 80, 1), (-3.0, 0.05, 6, 50, 0)]
    assert sc[0].name == "t-00000" and sc[1].name == "t-00000-r1" and sc[2].name == "t-00001"
    # a repeat has the same configuration and an id that records the repeat index
    assert sc[0].config_json == sc[1].config_json
    assert sc[1].id == scenario_id(sc[1].config_json, 1) != sc[0].id
    for s in sc:
        assert s.config.T == 0.5
        assert s.config_json == json.dumps(config_to_flat(s.config), sort_keys=True)
        assert s.id == scenario_id(s.config_json, s.repeat)


def test_named_scenarios_times_grid():
    study = parse_study(HEAD + """[grid]
N = [6, 8]
[[scenario]]
name = "a"
controller.A = -1.0
[[scenario]]
name = "b"
"cost.alpha_x" = 3.0
""", source="n.toml")
    names = [s.name for s in study.expand()]
    assert names == ["a-00000", "a-00001", "b-00000", "b-00001"]
    assert study.axes == ["N", "controller.A", "cost.alpha_x"]


def test_fingerprint_changes_with_any_scenario_field():
    a = parse_study(HEAD + "[base]\nT = 0.5\n").expand()
    b = parse_study(HEAD + "[base]\nT = 0.6\n").expand()
    assert study_fingerprint(a) == study_fingerprint(parse_study(HEAD + "[base]\nT = 0.5\n")
                                                     .expand())
    assert study_fingerprint(a) != study_fingerprint(b)


def test_paper_study_is_the_eight_presets_in_figure_order():
    study = load_study(STUDIES / "paper.toml")
    sc = study.expand()
    assert [s.name for s in sc] == list(PAPER_SCENARIOS)
    for s in sc:
        assert s.config == paper_scenario(s.name)
        assert s.config.T == 10.0
    # the study file states the preset's one departure from the engine defaults
    assert study.base == {"T": 10.0, "controller.phi_gain": 3.0}
    assert sc[0].config == config_replace(ScenarioConfig(), {"name": "fast-loose-sharp",
                                                             "controller.phi_gain": 3.0})


@pytest.mark.slow
def test_sensitivity_study_is_a_large_grid_over_controller_and_cost():
    study = load_study(STUDIES / "sensitivity.toml")
    assert study.n_scenarios() >= 1000
    for axis in ("controller.A", "cost.A_x", "cost.alpha_x", "controller.Lambda", "N",
                 "solver.method"):
        assert axis in study.grid and len(study.grid[axis]) >= 2
    sc = study.expand()
    assert len(sc) == study.n_scenarios()
    assert len({s.id for s in sc}) == len(sc)
    assert {s.config.T for s in sc} == {study.base["T"]}


def test_departures_study_is_the_paper_grid_under_each_reading():
    sc = load_study(STUDIES / "departures.toml").expand()
    assert len(sc) == 11 * 8
    by_variant: dict[str, list] = {}
    for s in sc:
        by_variant.setdefault(s.name.rsplit("-", 1)[0], []).append(s.config)
    presets = {(c.controller.A, c.cost.A_x, c.cost.alpha_x): c for c in by_variant["preset"]}
    paper = {(c.controller.A, c.cost.A_x, c.cost.alpha_x): c
             for c in map(paper_scenario, PAPER_SCENARIOS)}
    assert presets.keys() == paper.keys()
    for key, cfg in presets.items():  # "preset" is the paper preset, field for field
        assert config_replace(cfg, {"name": paper[key].name}) == paper[key]
    literal = by_variant["literal"]
    assert {(c.dt_h, c.chaining) for c in literal} == {(1e-3, "block")}
    for variant, cfgs in by_variant.items():  # each variant changes only its own fields
        assert len(cfgs) == 8, variant
        for c in cfgs:
            base = presets[(c.controller.A, c.cost.A_x, c.cost.alpha_x)]
            diff = {k for k, v in config_to_flat(c).items() if config_to_flat(base)[k] != v}
            assert diff <= {"name", "dt_h", "chaining", "controller.accel_source",
                            "solver.method", "solver.warm_start", "controller.adaptive",
                            "controller.phi_gain"}, (variant, diff)
            assert (diff - {"name"}) or variant == "preset", variant


# ------------------------------------------------------- study-file rules (issue 13)


@pytest.mark.parametrize("table, first, second", [
    ('[grid]\n"controller.A" = [-3.0, -0.3]\ncontroller.A = [-1.0]\n',
     '"controller.A"', "controller.A"),
    ('[base]\n"cost.A_x" = 0.1\n[base.cost]\nA_x = 0.2\n', '"cost.A_x"', "cost.A_x"),
    ('[base]\ncost.A_x = 0.1\n"cost.A_x" = 0.2\n', "cost.A_x", '"cost.A_x"'),
    ('[[scenario]]\nname = "a"\n"controller.A" = -3.0\ncontroller.A = -1.0\n',
     '"controller.A"', "controller.A"),
    ('[base.exact]\n"params.k" = 90.0\nparams.k = 100.0\n', 'exact."params.k"',
     "exact.params.k"),
])
def test_a_key_given_twice_in_two_spellings_is_an_error_naming_both(table, first, second):
    msg = err(HEAD + table)
    key = second.replace('"', "")
    assert f" {key}: given twice, as {first} and as {second}; keep one of them" in msg
    assert msg.startswith("bad.toml: [")


@pytest.mark.parametrize("table, values", [
    ('[grid]\n"cost.alpha_x" = [2, 2.0]\n', "values 2 and 2.0 are equal"),
    ('[grid]\n"nominal.values" = [[0, 0.1], [0.0, 0.1]]\n',
     "values [0, 0.1] and [0.0, 0.1] are equal"),
])
def test_duplicate_axis_values_compare_numerically(table, values):
    msg = err(HEAD + table)
    assert values in msg and "list each value once" in msg


def test_zip_accepts_repeated_values_but_not_a_repeated_position():
    # issue 21: a weight repeated next to distinct plant values is a valid zip
    study = parse_study(HEAD + '[zip]\n"cost.A_x" = [0.1, 0.10]\nN = [6, 8]\n')
    assert [(s.config.cost.A_x, s.config.N) for s in study.expand()] == [(0.1, 6), (0.1, 8)]
    msg = err(HEAD + '[zip]\n"cost.A_x" = [0.1, 0.2, 0.10]\nN = [6, 8, 6]\n')
    assert msg.startswith("bad.toml: [zip]: positions 1 and 3 are equal in every list")


def test_a_non_utf8_study_file_is_a_message(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[study]\nname = "t"\ndescription = "Mühle"\n'.encode("latin-1"))
    with pytest.raises(StudyError) as info:
        load_study(path)
    assert str(info.value) == (f"{path}: not UTF-8 text (byte 0xfc on line 3); save the "
                               f"study file as UTF-8")


@pytest.mark.parametrize("table, expected", [
    ("[base]\ncost.A_x = 1" + "0" * 400 + "\n",
     "bad.toml: [base] cost.A_x: a 401-digit number is beyond the largest float"),
    ("[base]\nexact.params.k = 1" + "0" * 400 + "\n",
     "bad.toml: [base] exact.params.k: a 401-digit number is beyond the largest float"),
    ('[grid]\n"cost.A_x" = [0.1, 1' + "0" * 400 + "]\n",
     "bad.toml: [grid] cost.A_x: a 401-digit number is beyond the largest float"),
    ("[base]\nN = 1" + "0" * 30 + "\n", "bad.toml: [base] N: must be in [4, 10000000]"),
    ("[base]\nT = 1e308\n", "bad.toml: [base]: T: T/dt = inf controller steps; at most 1e+12"),
    ("[base]\ndt = 1e-300\n", "controller steps per horizon interval; at most 1e+12 ([base] "
                              "sets dt = 1e-300)"),
    ("[base]\nexact.params = 3\n", "bad.toml: [base] exact.params: a table of the plant's "
                                   "parameters; name each one, e.g. exact.params.k = 100.0"),
])
def test_overflowing_and_absurd_values_name_the_file_and_key(table, expected):
    assert expected in err(HEAD + table)


def test_scenario_key_that_is_not_a_table_of_tables():
    msg = err("scenario = [1, 2]\n" + HEAD)
    assert msg == ("bad.toml: scenario: entry #1 is 1, not a table; write each named "
                   'scenario as a [[scenario]] table with name = "..." and its field '
                   "overrides")


def reference_expansion(study):
    """The expansion order written out with itertools: named, grid, zip, repeat."""
    import itertools

    named = study.named or ((None, {}),)
    combos = [(g, z) for g in itertools.product(*study.grid.values())
              for z in range(len(next(iter(study.zip.values()))) if study.zip else 1)]
    out = []
    for sname, over in named:
        for j, (g, z) in enumerate(combos):
            values = dict(zip(study.grid, g, strict=True))
            values.update({k: v[z] for k, v in study.zip.items()})
            values.update(over)
            for r in range(study.repeats):
                out.append((sname, j, r, values))
    return out


def test_any_scenario_can_be_built_alone_and_equals_the_expansion():
    study = parse_study(HEAD + """repeats = 2
[grid]
"controller.A" = [-3.0, -1.0, -0.3]
"cost.A_x" = [0.1, 0.05]
[zip]
N = [6, 8]
"solver.iterations" = [50, 80]
[[scenario]]
name = "a"
cost.alpha_x = 2.0
[[scenario]]
name = "b"
cost.alpha_x = 6.0
""", source="g.toml")
    sc = study.expand()
    assert study.n_configs() == 2 * 3 * 2 * 2 and len(sc) == 2 * study.n_configs()
    ref = reference_expansion(study)
    assert len(ref) == len(sc)
    for s, (sname, j, r, values) in zip(sc, ref, strict=True):
        assert s.name == (f"{sname}-{j:05d}" if r == 0 else f"{sname}-{j:05d}-r{r}")
        flat = config_to_flat(s.config)
        assert all(flat[k] == v for k, v in values.items()), (s.name, values)
        alone = study.scenario(s.index)
        assert (alone.index, alone.id, alone.name, alone.config) == \
            (s.index, s.id, s.name, s.config)
    with pytest.raises(IndexError):
        study.scenario(len(sc))


def test_a_huge_study_is_counted_without_expanding_it():
    axes = "\n".join(f'"{k}" = [{", ".join(str(0.01 * (i + 1)) for i in range(10))}]'
                     for k in ("cost.A_x", "cost.B_x", "cost.A_u", "controller.Lambda"))
    study = parse_study(HEAD + "repeats = 1000\n[grid]\n" + axes + "\n"
                        + '"controller.A" = [-1, -2, -3, -4, -5, -6, -7, -8, -9, -10]\n')
    assert study.n_scenarios() == 10**8
    last = study.scenario(10**8 - 1)
    assert last.name == "t-99999-r999" and last.config.controller.A == -10
