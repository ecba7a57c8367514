"""The applications above the libraries: the command line, the paper's experiment, training, the policy comparison.

Nothing in ``formation_env``, ``controllers`` or ``baselines`` imports from here.
"""
