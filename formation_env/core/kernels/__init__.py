"""The compiled step of a batch's copies, one module per part, in the layouts of :mod:`formation_env.core.model.layout`.

- :mod:`~formation_env.core.kernels.physics`: wheels and robot motion (eq. (5)-(6)), virtual
  vehicles, the projection onto the path.
- :mod:`~formation_env.core.kernels.error_state`: a robot's error state (eq. (7)-(9)), the inputs a
  step realised (eq. (8)), the spacing errors between neighbours.
- :mod:`~formation_env.core.kernels.observation`, :mod:`~formation_env.core.kernels.reward` (the
  stage cost of eq. (10), as named terms), :mod:`~formation_env.core.kernels.metrics`.
- :mod:`~formation_env.core.kernels.step`: a copy's reset, step or episode step and its outputs
  (termination included), and the one kernel over a call's copies; :mod:`~formation_env.core.kernels.task`
  the task's constants and the outputs' arrays.
- :mod:`~formation_env.core.kernels.start`, :mod:`~formation_env.core.kernels.episodes`,
  :mod:`~formation_env.core.kernels.scenario_pool`: an episode's seeded start, the vector step's
  episode bookkeeping, the pool of scenarios stacked for the kernels.
"""
