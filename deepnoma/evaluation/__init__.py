"""Evaluation: figures and comparison tables over the test scenario (``deepnoma.test_scenario``)."""

__all__: list[str] = []  # the modules of the package are its public parts
