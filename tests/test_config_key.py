"""The key covers the config: every leaf of every stage's config, changed one at a time to
another value of its type, and every choice of every config group change the stage's key;
only the keys that say where output goes or how a stage is run are left out, each named here
with its reason. And the stage is part of what may be reused: two stages whose configs hash
alike never reuse each other's run. In-process: configs composed with Hydra's compose API as
the entry points compose them (:func:`pipelines.common.plain`), in one Hydra session for the
module, each config and set of overrides once (:func:`_plain`)."""

from __future__ import annotations

import copy
from pathlib import Path

import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from stppc.store import tracking

pytestmark = [pytest.mark.unit]

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
#: Stage -> (Hydra config name, the function giving the stage's key of a plain config).
KEYED = {
    "simulate": ("config", tracking.config_hash),
    "compare": ("compare", tracking.config_hash),
    "ablate": ("ablate", tracking.config_hash),
    "robustness": ("robustness", tracking.config_hash),
    "tradeoff": ("tradeoff", tracking.config_hash),
    "frontier": ("frontier", tracking.config_hash),
}
#: Keys deliberately outside every computing stage's key: where output goes and how the run
#: is done, not what is computed (:data:`stppc.store.tracking.NON_SEMANTIC_KEYS`). Written out here,
#: not imported: a key that leaves the hash must be added here on purpose.
NOT_KEYED = {"out_dir", "force", "results_root", "progress",
             "force_size", "max_hours"}  # the size and wall-time guards: whether to start
#: Keys of the check stage outside its key (:func:`stppc.analysis.gate.scenario_hash` keys the
#: scenario the golden file holds): which golden file to read and whether to rewrite it.
CHECK_NOT_KEYED = {"gate.golden", "gate.mode"}
#: Groups of the simulation config. Left out: ``sobol`` (the robustness stage's design points,
#: the ``robustness`` node its config and the tradeoff config share) and ``unknowns`` (the table
#: of sampled unknowns the robustness, tradeoff and frontier configs select into their own
#: nodes); their leaves are covered through those stages' keys
#: (test_every_leaf_changes_the_stages_key).
GROUPS = sorted(p.name for p in CONF.iterdir() if p.is_dir()
                and p.name not in ("hydra", "sobol", "unknowns"))


def _register():
    """Every schema the configs name (:func:`stppc.config.loader.register`, as each entry point
    registers its own): importing the entry points no longer registers the simulation
    schema, so without this the file passes only after another one registered it."""
    import pipelines.common  # noqa: F401  (the entry points' plumbing: plain)
    from stppc.config import loader

    loader.register()


@pytest.fixture(scope="module")
def session():
    _register()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF), job_name="key"):
        yield


#: Composed configs by (config name, overrides): several tests take the same ones, and a
#: composition costs a fifth to a third of a second.
_COMPOSED: dict = {}


def _plain(config_name: str, overrides=()) -> dict:
    """The plain config as the entry points get it (:func:`pipelines.common.plain`), composed
    once per module and overrides (a copy)."""
    from pipelines.common import plain

    key = (config_name, *overrides)
    if key not in _COMPOSED:
        _COMPOSED[key] = plain(compose(config_name=config_name,
                                       overrides=["out_dir=/tmp/key", *overrides]))
    return copy.deepcopy(_COMPOSED[key])


def _leaves(node, prefix=""):
    """(dotted path, value) of every leaf; list items are leaves of their own (``a.0``)."""
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list):
        items = ((str(k), v) for k, v in enumerate(node))
    else:
        yield prefix, node
        return
    empty = True
    for k, v in items:
        empty = False
        yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    if empty:
        yield prefix, node


def _other(value):
    """A different value of the same type."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 1.5 + 1.0
    if isinstance(value, str):
        return value + "_other"
    if value is None:
        return 1.0
    if isinstance(value, list):
        return [*value, 0.0]
    if isinstance(value, dict):
        return {**value, "other": 1.0}
    raise TypeError(type(value))


def _set(cfg: dict, path: str, value) -> dict:
    out = copy.deepcopy(cfg)
    *parents, last = path.split(".")
    node = out
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return out


def _top(path: str) -> str:
    return path.split(".", 1)[0]


@pytest.mark.parametrize("stage", sorted(KEYED))
def test_every_leaf_changes_the_stages_key(session, stage):
    name, key = KEYED[stage]
    base = _plain(name)
    k0 = key(base)
    leaves = [(p, v) for p, v in _leaves(base) if _top(p) not in NOT_KEYED]
    assert len(leaves) > 30  # the whole config, not a part of it
    same = [p for p, v in leaves if key(_set(base, p, _other(v))) == k0]
    assert same == [], f"{stage}: changing these keys leaves its key unchanged: {same}"
    for p in NOT_KEYED & set(base):  # and the keys left out are left out on purpose
        assert key(_set(base, p, _other(base[p]))) == k0


def test_every_leaf_of_the_check_stage_changes_its_key_but_the_gates_own(session):
    from stppc.analysis import gate

    base = _plain("check")
    k0 = gate.scenario_hash(base)
    leaves = [(p, v) for p, v in _leaves(base) if _top(p) not in NOT_KEYED]
    same = sorted(p for p, v in leaves if gate.scenario_hash(_set(base, p, _other(v))) == k0)
    assert same == sorted(CHECK_NOT_KEYED)


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@pytest.mark.slow  # an exhaustive sweep (8 s): make test-slow runs it
@pytest.mark.timeout(120)
def test_every_group_choice_changes_the_key(session):
    """Through composition: every option of every group must reach the plain config the key
    is taken of, and no two options of a group give one key."""
    base = tracking.config_hash(_plain("config"))
    for group in GROUPS:
        keys = {opt: tracking.config_hash(_plain("config", [f"{group}={opt}"]))
                for opt in _options(group)}
        assert len(set(keys.values())) == len(keys), f"two {group} choices, one key: {keys}"
        assert list(keys.values()).count(base) <= 1, f"{group}: more than one default"


def _off_default(group: str) -> str:
    """The first option of ``group`` that changes the simulation config's key (the last one
    if none does, which the assertion below then reports)."""
    base = tracking.config_hash(_plain("config"))
    return next(o for o in _options(group)
                if tracking.config_hash(_plain("config", [f"{group}={o}"])) != base
                or o == _options(group)[-1])


@pytest.mark.slow  # an exhaustive sweep (3-5 s per stage): make test-slow runs it
@pytest.mark.timeout(120)
@pytest.mark.parametrize("stage", ["compare", "ablate", "robustness", "tradeoff", "frontier"])
def test_a_group_choice_changes_every_stages_key(session, stage):
    """The other stages compose the same groups: one option off the default per group (the
    one that is off the default of the simulation config), composed once per stage."""
    name, key = KEYED[stage]
    base_cfg = _plain(name)
    base = key(base_cfg)
    for group in (g for g in GROUPS if len(_options(g)) > 1):  # leader: one option
        opt = _off_default(group)
        assert key(_plain(name, [f"{group}={opt}"])) != base, f"{stage}: {group}={opt}"


def test_a_leaf_given_as_an_override_reaches_the_key(session):
    """One scalar leaf of every group through the command-line path (typed by the schema)."""
    base_cfg = _plain("config")
    base = tracking.config_hash(base_cfg)
    for group in GROUPS:
        if not isinstance(base_cfg.get(group), dict):
            continue  # a switch group (observer, aux, shift) sets keys of another group
        path, value = next((p, v) for p, v in _leaves(base_cfg[group], group)
                           if isinstance(v, (int, float, str)) and ".0" not in p
                           and not isinstance(v, bool))
        override = f"{path}={_other(value)}"
        assert tracking.config_hash(_plain("config", [override])) != base, override


def test_configs_hashing_alike_are_not_reusable_across_stages(session, tmp_path):
    sim, abl = _plain("config"), _plain("ablate")
    assert tracking.config_hash(sim) == tracking.config_hash(abl)  # why the stage is checked

    def produce(cfg, staging):
        staging.write_parquet(pd.DataFrame({"x": [1.0]}), "t.parquet")
        return "ok", {}

    out = tmp_path / "run"
    tracking.tracked_run("simulate", sim, out, produce)
    assert tracking.reusable(out, sim, stage="simulate") is not None
    assert tracking.reusable(out, abl, stage="ablate") is None
    for stage in ("ablate", "compare", "robustness", "tradeoff", "frontier"):
        assert tracking.reusable(out, sim, stage=stage) is None


def test_the_figures_key_covers_its_parameters(session, tmp_path, monkeypatch):
    """The figures stage's key (its inputs, code and parameters): every leaf of its config
    but where it reads and writes and ``force`` changes it. Taken from the stage itself, at
    the point where it looks for its previous run."""
    from pipelines.common import plain
    from stppc.stages import figures
    from stppc.stages import simulate as stages

    results = tmp_path / "results"
    stages.simulate_stage(_plain("config", ["solver.t_end=1", "solver.sample_dt=0.01"]),
                          results / "simulate")
    keys = []

    class Stop(Exception):
        pass

    def capture(path, key, force=False):
        keys.append(key)
        raise Stop

    monkeypatch.setattr(figures, "cached_record", capture)

    def key_of(cfg):
        with pytest.raises(Stop):
            figures.figures_stage(cfg)
        return keys[-1]

    base = plain(compose(config_name="figures", overrides=[f"results={results}",
                                                           f"out_dir={tmp_path / 'figs'}"]))
    k0 = key_of(base)
    changed = {"dpi": base["dpi"] + 1,
               "formats": ["svg" if f == "png" else f for f in base["formats"]]}
    for k, v in changed.items():
        assert key_of({**base, k: v}) != k0, k
    left_out = {"results", "out_dir", "force"}
    assert set(base) <= left_out | set(changed), set(base) - left_out - set(changed)
    assert key_of({**base, "out_dir": str(tmp_path / "elsewhere")}) == k0
