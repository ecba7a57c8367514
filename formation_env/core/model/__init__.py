"""The robot and task model and its definitions: plain numpy functions, small classes and frozen configs.

Kinematics (eq. (1), (5)-(9)), reference paths and their arc-length tables, the formation graph
(Sec. II-A), :class:`~formation_env.core.model.config.FormationConfig` and its ranges, the layouts of
the arrays that cross module boundaries, the sensing/actuation/timing faults the env injects, and the
discrete action set. Nothing here steps a batch: that is :mod:`formation_env.core.kernels`.
"""
