"""The schema's defaults as Hydra's base configs: each default lives once, in the schema.

:func:`register` stores, in Hydra's ``ConfigStore``, every node's defaults
(``run.config.defaults`` of its dataclass):

* ``gp_torchrl_run``: the top level (:class:`~gp_torchrl.run.experiment.RunConfig`: ``seed``,
  ``env``, ``evolution``, the final steps...), the first entry of conf/config.yaml's defaults;
* ``schema/algo/<name>``: each registered algorithm's ``algo`` node, the first entry of
  ``conf/algo/<name>.yaml``'s defaults (``/schema/algo/<name>@algo``);
* ``schema/<group>/<name>`` (``default``, or one per kind): the top-level groups an algorithm
  reads (GP-DQN's ``buffer`` and ``target``, distill's ``teacher`` kinds), the first entry of
  each option's file.

The YAML files under ``conf/`` then hold only what differs from these defaults, each with a
one-line why (tests/test_guarantees.py holds every YAML key to a schema key and to a value that
is not its default). The composed config has every key, so an override needs no ``+`` and
``.hydra/config.yaml`` records the whole run. ``scripts/*.py`` call :func:`register` before
Hydra composes; so does ``import gp_torchrl`` (for Hydra's compose API in one's own code). It
also registers the resolvers ``env_folder`` (the run folder's env part: ``env.name``, or the id)
and ``inside`` (the overrides' part of the run folder's path with every ``.``/``..`` part made
``_``: an override value such as ``env.name=../../x`` cannot lead the folder out of outputs/;
a part too long for a file name is cut and given a digest of the whole).
"""

from __future__ import annotations

import hashlib

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from gp_torchrl.algorithms import ALGORITHMS
from gp_torchrl.rl.env_config import env_folder
from gp_torchrl.run.config import defaults
from gp_torchrl.run.experiment import RunConfig

__all__ = ["inside", "register"]


# a path part longer than this many bytes is shortened (file systems refuse names over 255)
_PART_BYTES = 200


def _short(part: str) -> str:
    """``part``, or, past :data:`_PART_BYTES` bytes, its head and a digest of the whole: the same
    overrides always name the same folder (so the command resumes), and a distinct one."""
    if part in (".", ".."):
        return "_"
    raw = part.encode()
    if len(raw) <= _PART_BYTES:
        return part
    head = raw[:_PART_BYTES - 17].decode(errors="ignore")
    return f"{head}_{hashlib.sha256(raw).hexdigest()[:16]}"


def inside(path: str) -> str:
    """``path`` (Hydra's ``override_dirname``) with its ``.`` and ``..`` parts made ``_``, each
    part at most :data:`_PART_BYTES` bytes (:func:`_short`) and no leading ``/``: a relative path
    that stays below the folder it is joined to, whatever the length of the command line."""
    return "/".join(_short(part) for part in str(path).split("/")).lstrip("/")


def register() -> None:
    """Store the schema's defaults in Hydra's ConfigStore (idempotent)."""
    OmegaConf.register_new_resolver("env_folder", env_folder, replace=True)
    OmegaConf.register_new_resolver("inside", inside, replace=True)
    store = ConfigStore.instance()
    store.store(name="gp_torchrl_run", node=defaults(RunConfig))
    for name, cls in ALGORITHMS.items():
        store.store(group="schema/algo", name=name, node={"name": name, **{
            k: v for k, v in defaults(cls.schema).items() if k != "name"}})
        for group_name, schema in cls.schema.top_groups.items():
            kinds = schema if isinstance(schema, dict) else {"default": schema}
            for kind, kind_schema in kinds.items():
                store.store(group=f"schema/{group_name}", name=kind,
                            node=defaults(kind_schema))
