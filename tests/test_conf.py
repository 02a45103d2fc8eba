"""conf/'s YAML files hold only what differs from the schema: every key a schema key, no value a
restated default (the default lives once, in the schema; run/hydra_conf.py makes it the base of
every file).

The files of a group (``conf/<group>/<option>.yaml``) are checked against their node's schema
defaults; the tuned files (``conf/tuned/<env>_<algo>.yaml``, ``conf/teacher/tuned/``) against
the config composed without them (a tuned value equal to what the run has anyway says
nothing).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import compose_cfg
from omegaconf import OmegaConf

import gp_torchrl  # noqa: F401  (registers the schema's base configs)
from gp_torchrl.algorithms import ALGORITHMS
from gp_torchrl.run.config import defaults
from gp_torchrl.run.experiment import RunConfig

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
MISSING = object()


def _leaves(node, prefix=""):
    if isinstance(node, dict) and (node or not prefix):
        for k, v in node.items():
            yield from _leaves(v, f"{prefix}{k}.")
    else:
        yield prefix[:-1], node


def _get(node, dotted: str):
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return MISSING
        node = node[part]
    return node


def _values(path: Path) -> tuple[dict, bool]:
    """A YAML file's values (its defaults list and Hydra's own node aside), and whether it is
    ``# @package _global_``."""
    text = path.read_text()
    node = OmegaConf.to_container(OmegaConf.load(path))
    node = {k: v for k, v in (node or {}).items() if k not in ("defaults", "hydra")}
    return node, "@package _global_" in text.splitlines()[0]


def _base(path: Path) -> dict:
    """The defaults a file of ``conf/`` overrides, as a top-level config."""
    group = path.parent.relative_to(CONF).as_posix()
    run = defaults(RunConfig)
    if group == ".":
        return run
    if group == "algo":
        return {**run, "algo": defaults(ALGORITHMS[path.stem].schema)}
    if group == "env":
        return run
    for cls in ALGORITHMS.values():  # a top group of an algorithm (buffer, target, teacher)
        schema = cls.schema.top_groups.get(group)
        if schema is None:
            continue
        if isinstance(schema, dict):
            kind = _values(path)[0].get("kind", path.stem)
            schema = schema[kind]
        return {group: defaults(schema)}
    raise AssertionError(f"{path}: no schema for the group {group}")


IDENTITY = ("algo.name", "env.id")  # what a file is (its env's id, its algorithm) is always said
GROUP_FILES = sorted(p for p in CONF.rglob("*.yaml")
                     if p.parent.name not in ("tuned", "launcher"))


@pytest.mark.parametrize("path", GROUP_FILES, ids=lambda p: str(p.relative_to(CONF)))
def test_every_yaml_value_is_a_schema_key_off_its_default(path):
    node, global_ = _values(path)
    group = path.parent.relative_to(CONF).as_posix()
    if not global_ and group != ".":
        node = {group: node}
    base = _base(path)
    restated, unknown = [], []
    for dotted, value in _leaves(node):
        default = _get(base, dotted)
        if default is MISSING:
            unknown.append(dotted)
        elif value == default and dotted not in IDENTITY and not dotted.endswith(".kind"):
            restated.append(f"{dotted}={value!r}")
    assert not unknown, f"{path.name}: not schema keys: {unknown}"
    assert not restated, f"{path.name}: restates the schema's defaults: {restated}"


TUNED = sorted((CONF / "tuned").glob("*.yaml"))


@pytest.mark.slow
@pytest.mark.parametrize("path", TUNED, ids=lambda p: p.stem)
def test_every_tuned_value_changes_the_config(path):
    env, algo = path.stem.rsplit("_", 1)
    with_tuned = OmegaConf.to_container(compose_cfg([f"env={env}", f"algo={algo}"]),
                                        resolve=True)
    without = OmegaConf.to_container(compose_cfg([f"env={env}", f"algo={algo}", "~tuned"]),
                                     resolve=True)
    node, _ = _values(path)
    same = [dotted for dotted, value in _leaves(node)
            if _get(without, dotted) == _get(with_tuned, dotted) == value]
    unknown = [dotted for dotted, _ in _leaves(node) if _get(with_tuned, dotted) is MISSING]
    assert not unknown, f"{path.name}: not config keys: {unknown}"
    assert not same, f"{path.name}: values the config has without the file: {same}"


TEACHER_TUNED = sorted((CONF / "teacher" / "tuned").glob("*.yaml"))


@pytest.mark.slow
@pytest.mark.parametrize("path", TEACHER_TUNED, ids=lambda p: p.stem)
def test_every_tuned_teacher_value_changes_the_teacher(path):
    kind, env = path.stem.split("_", 1)
    base = ["algo=distill", f"env={env}", f"teacher={kind}"]
    with_tuned = OmegaConf.to_container(compose_cfg(base).teacher, resolve=True)
    without = OmegaConf.to_container(compose_cfg([*base, "~teacher/tuned@teacher"]).teacher,
                                     resolve=True)
    node, _ = _values(path)
    unknown = [dotted for dotted, _ in _leaves(node) if _get(with_tuned, dotted) is MISSING]
    same = [dotted for dotted, value in _leaves(node)
            if _get(without, dotted) == _get(with_tuned, dotted) == value]
    assert not unknown, f"{path.name}: not teacher keys: {unknown}"
    assert not same, f"{path.name}: values the teacher has without the file: {same}"


def test_the_composed_config_has_every_schema_key_of_its_algorithm():
    # the base configs make every key overridable without '+', and .hydra/ records them all
    for name, cls in ALGORITHMS.items():
        cfg = OmegaConf.to_container(compose_cfg([f"algo={name}"]), resolve=True)
        for dotted, _ in _leaves(defaults(cls.schema), "algo."):
            assert _get(cfg, dotted) is not MISSING, (name, dotted)
        for dotted, _ in _leaves(defaults(RunConfig)):
            assert _get(cfg, dotted) is not MISSING, (name, dotted)


AUTO_FILES = sorted((CONF / "teacher" / "tuned").glob("auto_*.yaml"))


@pytest.mark.parametrize("path", AUTO_FILES, ids=lambda p: p.stem)
def test_teacher_auto_is_the_kind_and_settings_its_env_file_names(path):
    # algo=distill env=<env>, no teacher setting: the teacher that file names, exactly as if the
    # user had named its kind (with that kind's own tuned file)
    env = path.stem.split("_", 1)[1]
    kind = [d for d in OmegaConf.load(path).defaults if d.startswith("/teacher/")][0]
    kind = kind.split("/")[2].split("@")[0]
    auto = compose_cfg(["algo=distill", f"env={env}"]).teacher
    named = compose_cfg(["algo=distill", f"env={env}", f"teacher={kind}"]).teacher
    assert auto.kind == kind
    assert OmegaConf.to_container(auto) == OmegaConf.to_container(named)


def test_teacher_auto_elsewhere_is_sac_for_box_actions_and_ppo_for_discrete_ones():
    from gp_torchrl.rl.teacher import TEACHER_SCHEMAS, concrete_teacher

    auto = compose_cfg(["algo=distill", "env=gym", "env.id=BipedalWalker-v3"]).teacher
    assert OmegaConf.to_container(auto) == {"kind": "auto"}
    for box, kind in ((True, "sac"), (False, "ppo")):
        node = concrete_teacher(auto, box)
        assert OmegaConf.to_container(node) == defaults(TEACHER_SCHEMAS[kind])
    # teacher=sac at the schema's defaults is the same teacher (conf/teacher/sac.yaml adds none)
    sac = compose_cfg(["algo=distill", "env=gym", "teacher=sac"]).teacher
    assert OmegaConf.to_container(sac) == defaults(TEACHER_SCHEMAS["sac"])
    named = compose_cfg(["algo=distill", "env=mountaincar", "teacher=dqn"]).teacher
    assert concrete_teacher(named, False) is named


def test_a_setting_of_teacher_auto_at_the_schema_s_defaults_names_the_fix():
    from gp_torchrl.run.config import ConfigError, check_config

    cfg = compose_cfg(["algo=distill", "env=gym", "env.id=BipedalWalker-v3", "+teacher.lr=0.1"])
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['lr'\] in teacher.*name the kind"):
        check_config(cfg, RunConfig, ALGORITHMS)
