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
``_``: an override value such as ``env.name=../../x`` cannot lead the folder out of outputs/).
"""

from __future__ import annotations

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from gp_torchrl.algorithms import ALGORITHMS
from gp_torchrl.rl.env_config import env_folder
from gp_torchrl.run.config import defaults
from gp_torchrl.run.experiment import RunConfig

__all__ = ["inside", "register"]


def inside(path: str) -> str:
    """``path`` (Hydra's ``override_dirname``) with its ``.`` and ``..`` parts made ``_`` and no
    leading ``/``: a relative path that stays below the folder it is joined to."""
    parts = str(path).split("/")
    return "/".join("_" if part in (".", "..") else part for part in parts).lstrip("/")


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
