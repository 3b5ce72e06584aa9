import numpy as np
import pytest

from tandem.cell.loop_stats import BIN_NS, LoopStats


def test_percentiles_match_numpy_within_one_bin() -> None:
    rng = np.random.default_rng(3)
    durations = rng.gamma(2.0, 300_000.0, size=5000).astype(np.int64)  # ~0.6 ms typical, long tail
    stats = LoopStats(period_ns=10_000_000)
    for d in durations:
        stats.add(int(d))
    for q in (50.0, 90.0, 99.0):
        exact = float(np.percentile(durations, q, method="inverted_cdf")) / 1e6
        got = stats.percentile_ms(q)
        assert exact <= got + 1e-12, (q, exact, got)  # never optimistic
        assert got - exact <= BIN_NS / 1e6, (q, exact, got)  # by at most one bin
    assert stats.max_ns == int(durations.max())
    assert stats.ticks == 5000


def test_late_ticks_and_overflow_keep_the_exact_maximum() -> None:
    stats = LoopStats(period_ns=10_000_000)
    for d in (1_000_000, 10_000_000, 10_000_001, 250_000_000, -5):
        stats.add(d)
    assert stats.late == 2  # exactly one period is on time
    assert stats.max_ns == 250_000_000
    assert stats.percentile_ms(100.0) == pytest.approx(250.0)
    assert stats.percentile_ms(0.0) == 0.05  # the negative one counts as zero, read as its bin's upper edge


def test_empty_and_bad_input() -> None:
    assert LoopStats(1).percentile_ms(99.0) == 0.0
    with pytest.raises(ValueError, match="positive"):
        LoopStats(0)
    with pytest.raises(ValueError, match="within"):
        LoopStats(1).percentile_ms(101.0)
