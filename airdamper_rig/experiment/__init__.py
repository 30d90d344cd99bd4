"""Experiments run on a live graph from outside it: the sweep engine, what it hears, its bag, its operator.

Above ``bringup/`` and ``rosclient.py`` (it starts graphs and talks to them through a :class:`RosClient`),
below ``cli/``, whose verbs (``sweep``, ``tune``, ``campaign``, ``demo``) only parse arguments and call it.
The stepping decisions are pure: ``estimation/sweep_plan.py``.
"""
