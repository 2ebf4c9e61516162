"""Study files: parsing, expansion into runs, run identity, and errors that name file and field."""

from __future__ import annotations

import pytest
from task_toml import check_toml_file_errors
from test_studies_support import study_head, write_study, write_task

from jaxsoft.errors import ConfigError
from jaxsoft.studies import load_study, study_runs


@pytest.fixture()
def folder(tmp_path):
    write_task(tmp_path, "a")
    write_task(tmp_path, "b", mass=0.0)
    return tmp_path


def test_grid_times_settings_times_seeds(folder):
    path = write_study(folder, study_head("s") + """
        [[sweeps]]
        name = "main"
        tasks = ["a.toml", "b.toml"]
        [sweeps.grid]
        population = [8, 16]
        generations = [4, 5, 6]
        [[sweeps.settings]]
        perturb_m = 0.1
        perturb_deg = 10.0
        [[sweeps.settings]]
        perturb_m = 0.5
        perturb_deg = 60.0
        [[sweeps]]
        tasks = ["a.toml"]
        seeds = [7, 9]
        overrides = { ik_check = true, arms = { kaa = { limits = "measured" } } }
    """)
    study = load_study(path)
    assert study.name == "s" and [s.name for s in study.sweeps] == ["main", "sweep1"]
    main, second = study.sweeps
    assert main.n_runs == 2 * (2 * 3 * 2) * 3 and len(main.settings) == 12
    assert {(o.population, o.generations, o.perturb_m) for o in main.settings} == {
        (p, g, m) for p in (8, 16) for g in (4, 5, 6) for m in (0.1, 0.5)}
    assert all(o.ik_check is False for o in main.settings)  # the top-level default
    assert second.seeds == (7, 9) and second.settings[0].ik_check is True  # the sweep's own wins
    assert second.settings[0].arms[0].limits == "measured"
    runs = study_runs(study)
    assert len(runs) == study.n_runs == 72 + 2
    assert len({r.run_key for r in runs}) == len(runs)  # every run distinct
    assert len({r.setting_key for r in runs}) == 2 * 12 + 1  # seeds share a setting
    # Task paths resolve relative to the study file; the hash is of the file's content.
    assert runs[0].task.path == (folder / "a.toml").resolve() and runs[0].task.label == "a.toml"


def test_run_keys_are_stable_and_follow_the_task_content(folder):
    text = """
        [[sweeps]]
        tasks = ["a.toml"]
        grid = { population = [8, 16] }
    """
    path = write_study(folder, text)
    keys = [r.run_key for r in study_runs(load_study(path))]
    assert keys == [r.run_key for r in study_runs(load_study(path))]
    assert len(keys) == 2 and load_study(path).name == "study" and load_study(path).sweeps[0].seeds == (0,)
    write_task(folder, "a", mass=0.7)  # the task changed: its runs are new runs
    assert set(keys).isdisjoint(r.run_key for r in study_runs(load_study(path)))


@pytest.mark.parametrize("body, field, words", [
    ("tasks = ['a.toml']\npopulaton = 3", "sweeps[0].populaton", "unknown field"),
    ("tasks = []", "sweeps[0].tasks", "missing"),
    ("tasks = ['nope.toml']", "sweeps[0].tasks[0]", "no such task config"),
    ("tasks = ['a.toml', 'a.toml']", "sweeps[0].tasks[1]", "listed twice"),
    ("tasks = ['a.toml']\ngrid = { population = [8, 2] }", "sweeps[0].grid.population[1]", "must be >= 4"),
    ("tasks = ['a.toml']\ngrid = { population = 8 }", "sweeps[0].grid.population", "non-empty list"),
    ("tasks = ['a.toml']\ngrid = { population = [8, 8] }", "sweeps[0].grid.population", "listed twice"),
    ("tasks = ['a.toml']\ngrid = { seed = [1, 2] }", "sweeps[0].grid.seed", "unknown field"),
    ("tasks = ['a.toml']\noverrides = { mutation_prob = 1.5 }", "sweeps[0].overrides.mutation_prob", "in [0, 1]"),
    ("tasks = ['a.toml']\noverrides = { perturb_m = '0.1' }", "sweeps[0].overrides.perturb_m", "finite number"),
    ("tasks = ['a.toml']\noverrides = { generations = 2.5 }", "sweeps[0].overrides.generations", "integer"),
    ("tasks = ['a.toml']\noverrides = { ik_check = 1 }", "sweeps[0].overrides.ik_check", "true or false"),
    ("tasks = ['a.toml']\noverrides = { verify_perturb = -1 }", "sweeps[0].overrides.verify_perturb", ">= 0"),
    ("tasks = ['a.toml']\noverrides = { arms = { kaa = { robot = 'r2d2' } } }", "sweeps[0].overrides.arms.kaa.robot",
     "unknown robot"),
    ("tasks = ['a.toml']\noverrides = { arms = { kaa = { colour = 'red' } } }", "sweeps[0].overrides.arms.kaa.colour",
     "unknown field"),
    ("tasks = ['a.toml']\nseeds = [1, 1]", "sweeps[0].seeds", "listed twice"),
    ("tasks = ['a.toml']\nseeds = 0", "sweeps[0].seeds", "1.."),
    ("tasks = ['a.toml']\ngrid = { population = [8] }\nsettings = [{ population = 16 }]",
     "sweeps[0].settings[0].population", "not both"),
    ("tasks = ['a.toml']\nsettings = [{ population = 16 }, { population = 16 }]", "sweeps[0].settings", "twice"),
])
def test_errors_name_the_file_and_the_field(folder, body, field, words):
    path = write_study(folder, "[[sweeps]]\n" + body + "\n")
    with pytest.raises(ConfigError) as e:
        load_study(path)
    assert e.value.source == str(path) and e.value.field == field, str(e.value)
    assert words in e.value.problem, str(e.value)


def test_file_level_errors(folder):
    check_toml_file_errors(load_study, folder / "missing.toml", write_study(folder, "[[sweeps]\n"))
    with pytest.raises(ConfigError, match="'sweeps': missing"):
        load_study(write_study(folder, "name = 'x'\n"))
    with pytest.raises(ConfigError, match="field 'sweeps\\[1\\].name': duplicate"):
        load_study(write_study(folder, "[[sweeps]]\nname='a'\ntasks=['a.toml']\n"
                                       "[[sweeps]]\nname='a'\ntasks=['b.toml']\n"))
    with pytest.raises(ConfigError, match="field 'colour': unknown"):
        load_study(write_study(folder, "colour = 1\n[[sweeps]]\ntasks=['a.toml']\n"))


def test_shipped_thesis_study():
    from pathlib import Path

    study = load_study(Path(__file__).resolve().parents[1] / "studies" / "thesis_parameters.toml")
    assert [s.name for s in study.sweeps] == ["table_4_2", "population", "perturbation"]
    assert all(s.seeds == tuple(range(10)) for s in study.sweeps)
    assert [o.population for o in study.sweeps[1].settings] == [30, 100, 300, 1000, 3000, 10000, 30000, 100000]
    assert all(o.ik_check is False and o.run_verify for s in study.sweeps for o in s.settings)
    assert [t.path.name for t in study.sweeps[0].tasks] == ["exp1_kaa_baxter.toml", "exp2_small_population.toml",
                                                           "exp3_large_perturbation.toml"]
    assert study.n_runs == len(study_runs(study)) == 30 + 80 + 50
