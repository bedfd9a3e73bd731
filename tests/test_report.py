import pytest

from deepnoma.evaluation.report import ci95, wilson95


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (10, 10, 0.7225, 1.0), (4, 5, 0.3755, 0.9638)],
)
def test_wilson_interval_matches_the_textbook_values(k, n, lo, hi):
    a, b = wilson95(k, n)
    assert a == pytest.approx(lo, abs=5e-5) and b == pytest.approx(hi, abs=5e-5)


def test_ci95_is_the_student_t_interval():
    mean, half = ci95([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(4.303 * 1.0 / 3**0.5)
    assert ci95([5.0]) == (5.0, 0.0)
