"""Function approximation, chapter by chapter (Sutton & Barto, chapters 9-11).

* ``features``: state features of joint states (aggregation, tiles, polynomial, Fourier, radial
  basis functions, a small network).
* ``rules``: the learning rules, each written once as a pure function over stacked members.
* ``objectives``: the exact objectives (VE, BE, PBE, TDE), the best linear approximation, the TD
  fixed point and the expected updates, from the model.

The exact targets they are measured against come from ``deepnoma.oracles.policy_evaluation``
(the NOMA joint MDP) and ``deepnoma.envs.baird`` (Baird's counterexample).
"""

__all__: list[str] = []  # the modules of the package are its public parts
