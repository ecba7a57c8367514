"""The pure core of the env: numpy and numba code over ``(batch, n_robots, ...)`` arrays, no gymnasium or pettingzoo.

Its folders are its layers:

- :mod:`~formation_env.core.model`: the robot and task model and its definitions: kinematics,
  reference paths and their tables, the formation graph, the config and its checks, the layouts of
  the arrays, the injected faults, the discrete actions.
- :mod:`~formation_env.core.kernels`: the compiled step of a batch's copies: physics, error states,
  observation, reward, metrics, the step itself, starts, episodes, the pool of scenarios.
- :mod:`~formation_env.core.runtime`: how compiled code is built and run: the compiler switches and
  their disk cache, the threads over a large batch and the copies they claim.
- :mod:`formation_env.core.sim`: :class:`~formation_env.core.sim.FormationSim`, the batched simulator
  the adapters drive.

Arrows point down: ``sim`` -> ``kernels`` -> ``model`` -> ``runtime.jit``; ``sim`` runs the kernels on
``runtime.threads``, and the kernels claim their copies through ``runtime.claims``.
"""
