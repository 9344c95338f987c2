import pytest

from agents.steptimes import StepTimes


def test_quantiles_are_nearest_rank_in_milliseconds() -> None:
    st = StepTimes()
    assert st.quantiles_ms() is None  # no step yet
    for k in range(1, 101):  # 1 ms ... 100 ms
        st.add(k / 1000)
    assert st.quantiles_ms() == (50.0, 99.0, 100.0)
    assert st.count == 100


def test_only_the_latest_steps_are_kept_but_the_maximum_counts_all() -> None:
    st = StepTimes(size=3)
    for s in (0.5, 0.001, 0.002, 0.003):
        st.add(s)
    assert st.quantiles_ms() == (2.0, 3.0, 500.0)
    assert st.count == 4


def test_at_least_one_step_is_kept() -> None:
    with pytest.raises(ValueError, match="size"):
        StepTimes(size=0)


def test_the_mean_cpu_time_counts_every_step() -> None:
    st = StepTimes(size=2)
    assert st.mean_cpu_ms() is None
    for wall, cpu in [(0.010, 0.001), (0.020, 0.002), (0.030, 0.006)]:
        st.add(wall, cpu)
    assert st.mean_cpu_ms() == 3.0  # (1 + 2 + 6) / 3 ms, the dropped first step included
