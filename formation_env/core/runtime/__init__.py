"""How the core's compiled code is built and run.

:mod:`~formation_env.core.runtime.jit`: the numba decorators and the disk cache keyed on the whole
core tree; :mod:`~formation_env.core.runtime.threads`: the threads over a large batch's copies, which
claim them in chunks (:mod:`~formation_env.core.runtime.claims`).
"""
