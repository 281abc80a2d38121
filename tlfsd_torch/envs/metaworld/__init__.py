"""MetaWorld's wall tasks as a source of labelled demonstrations and a place to run TLFSD (needs ``metaworld``).

Install with ``pip install 'tlfsd_torch[metaworld]'`` (MetaWorld 3.x with ``mujoco>=3.3,<3.17``:
newer mujoco breaks MetaWorld's mocap reset).

Tasks: ``reach-wall-v3`` (bring the hand to a goal behind a wall), ``push-wall-v3`` (push the puck
round the wall to a goal on the table) and ``pick-place-wall-v3`` (lift the puck over the wall).
The wall is the box x in [-0.02, 0.22] m, y in [0.74, 0.76] m, z in [0, 0.12] m.

What the adapter adds to ``gymnasium.make("Meta-World/MT1", env_name=...)``:

- **Seeded episodes.** MetaWorld's MT1 wrapper picks one of its 50 layouts at random on each
  reset; :meth:`MetaWorldTask.reset` makes a seed one layout: ``seed % 50`` of MetaWorld's own
  ``MT1(name, seed=seed // 50)``, so any number of distinct, reproducible layouts exist.
- **Wall contacts**, read from ``data.contact``: any contact of the wall with something other
  than the table (the hand, the fingers, the puck).
- **Labels**: an episode is successful when the env reports success within its 500 steps *and*
  nothing touched the wall (:attr:`Episode.label`). The benchmark scores policies the same way.
- **Demonstrators** (:func:`demonstrations`): MetaWorld's scripted expert (successful), and
  realistic failures: the straight controller (a P-controller at the goal), and a careless expert
  that clears the wall by a random, too small margin; or a crowd of people going over the wall or
  round either end of it with random margins (``demonstrator="crowd"``, :func:`route_controller`).
  Every episode is labelled by the env, not by what the demonstrator meant.
- **A TLFSD policy** (:class:`PlanFollower`): plans the hand path from the observed hand start
  through the object (a via point at the demonstrated grasp phase, where the task has one) to the
  goal, and follows it with the P-controller ``a = clip(k (target - hand), -1, 1)``, ``k = 25``,
  with the demonstrated gripper profile.

The adapter implements the simulator protocol (:mod:`tlfsd_torch.envs.simulator`) in four modules:
:mod:`.task` (:class:`MetaWorldTask`, :class:`Episode`), :mod:`.controllers` (the scripted
controllers), :mod:`.demos` (:class:`MetaWorldDemos`, :func:`demonstrations`) and :mod:`.follower`
(:class:`PlanFollower`); every name below is importable from here.

>>> task = MetaWorldTask("reach-wall-v3")                                   # doctest: +SKIP
>>> demos = demonstrations(task, n_successful=5, n_failed=5, seed=1000)     # doctest: +SKIP
>>> model = TLFSD(resample="time").fit(demos.successful, demos.failed)      # doctest: +SKIP
>>> task.run(PlanFollower(model, demos), seed=0).label                      # doctest: +SKIP
True

Units: metres (MetaWorld's world frame) and env steps (``frame_skip = 5`` physics steps of 2.5 ms:
12.5 ms, so 80 steps a second; exported datasets say ``fps = 80``).
"""

from __future__ import annotations

from ..simulator import Controller as Controller  # the callable type; not in __all__, as before
from .controllers import GAIN, ROUTES, careless_expert, expert_controller, route_controller, straight_controller
from .demos import (
    APPROACH,
    MetaWorldDemos,
    bc_features,
    behaviour_cloning_pairs,
    demonstrations,
    export_metaworld_demos,
)
from .demos import Demonstrator as Demonstrator  # the demonstrator names; not in __all__, as before
from .follower import PlanFollower
from .task import MOCAP_STEP, TASKS, WALL_BOX, Episode, MetaWorldTask

__all__ = ["TASKS", "MetaWorldTask", "Episode", "MetaWorldDemos", "demonstrations", "PlanFollower",
           "expert_controller", "straight_controller", "careless_expert", "export_metaworld_demos", "WALL_BOX",
           "bc_features", "behaviour_cloning_pairs", "ROUTES", "route_controller", "GAIN", "MOCAP_STEP", "APPROACH"]
