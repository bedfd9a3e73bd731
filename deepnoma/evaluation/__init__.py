"""Evaluation: figures and comparison tables over the test scenario (``deepnoma.test_scenario``)."""
