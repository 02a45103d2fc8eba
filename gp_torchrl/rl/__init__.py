"""The TorchRL side: env lanes, episode accounting, assessment, actors and teachers.

* :mod:`.spaces`: which env spaces are usable (flat observations; Discrete or bounded Box actions).
* :mod:`.envs`: K individuals x N lanes as one TorchRL env (construction, seeding, workers).
* :mod:`.assessment`: exact episode accounting (``EpisodeTracker``) and greedy ``assess``.
* :mod:`.actors`: TorchRL actors (Q-value, policy, probabilistic) around a batched module.
* :mod:`.policies`: a saved ``best.json`` / ``pareto.json`` entry back as an actor.
* :mod:`.teacher`: neural DQN / PPO teachers for distillation, trained with TorchRL's parts.
"""
