"""The live-rate feeder drops exactly the frames a one-frame camera buffer would (fake clock)."""

import pytest

from mvrope.slam.realtime import feed_in_real_time


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def run(costs, period=1.0):
    clock = FakeClock()

    def process(n):
        clock.t += costs[n]

    return feed_in_real_time([period * n for n in range(len(costs))], process, clock, clock.sleep)


def test_fast_consumer_gets_every_frame_and_waits_for_each():
    report = run([0.5] * 10)
    assert report.fed == tuple(range(10)) and report.kept_up
    assert report.wall_s == pytest.approx(9.5)          # the last frame arrives at 9 s and takes 0.5 s
    assert report.max_latency_s == pytest.approx(0.5)


def test_slow_consumer_takes_the_newest_frame_and_drops_the_rest():
    # 2.5 periods a frame: frame 0 ends at 2.5 (frames 1, 2 arrived: take 2, drop 1), frame 2 ends
    # at 5.0 (3, 4, 5 arrived: take 5), frame 5 ends at 7.5 (take 7), 7 ends at 10.0 (8, 9: take 9)
    report = run([2.5] * 10)
    assert report.fed == (0, 2, 5, 7, 9)
    assert report.dropped == (1, 3, 4, 6, 8)
    assert report.wall_s == pytest.approx(12.5)
    assert report.max_latency_s == pytest.approx(3.5)   # frame 9 arrived at 9, done at 12.5


def test_one_slow_frame_costs_only_the_frames_behind_it():
    costs = [0.1] * 8
    costs[2] = 3.2                                      # ends at 5.2: frames 3, 4 dropped, 5 taken
    report = run(costs)
    assert report.dropped == (3, 4)
    assert report.fed == (0, 1, 2, 5, 6, 7)


def test_decreasing_arrival_times_are_refused():
    with pytest.raises(ValueError, match="must not decrease"):
        feed_in_real_time([0.0, 1.0, 0.5], lambda n: None)
