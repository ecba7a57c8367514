"""The compiled step of a batch's copies, one module per part, all reading the layouts of :mod:`formation_env.core.model.layout`.

Physics (wheels, motion, virtual vehicles, projection), the task's outputs (error states,
observation, reward, metrics, termination), an episode's seeded start, the vector step's episode
bookkeeping, and the pool of scenarios stacked for the kernels.
"""
