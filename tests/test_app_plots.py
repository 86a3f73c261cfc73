"""The live plots' history: its samples span the plot window at any frame rate."""

import numpy as np
import pytest

from app.server import PLOT_WINDOW_S, _History


@pytest.mark.parametrize("rate_hz", [1000.0, 240.0, 30.0])
def test_the_history_spans_the_window_whatever_the_frame_rate(rate_hz):
    h = _History()
    t = np.arange(0.0, 60.0, 1.0 / rate_hz)
    for x in t:
        h.push(float(x), {"f": 1.0})
    times, f = h.arrays(["f"])
    span = times[-1] - times[0]
    # a ring of 400 frames at 1 kHz would span 0.4 s: the axis the issue saw go blank
    assert PLOT_WINDOW_S - 0.1 <= span <= PLOT_WINDOW_S
    assert times[-1] == pytest.approx(t[-1], abs=1.0 / 30.0)
    assert np.all(np.diff(times) > 0) and np.all(f == 1.0)


def test_a_detection_between_kept_samples_still_shows_and_a_pause_adds_nothing():
    h = _History()
    for k in range(5000):  # 5 s at 1 kHz, detected only for 3 ms at t = 2.0005 s
        t = k * 1e-3
        h.push(t, {"detected": 1.0 if 2000 < k < 2004 else 0.0})
    times, det = h.arrays(["detected"])
    assert det.sum() == 1.0 and 2.0 < times[np.argmax(det)] < 2.0 + 2 * h.min_step_s
    n = len(times)
    for _ in range(100):  # paused: the same time again and again
        h.push(4.999, {"detected": 0.0})
    assert len(h.arrays(["detected"])[0]) == n


def test_time_going_back_starts_the_history_over():
    h = _History()
    for k in range(200):
        h.push(10.0 + 0.05 * k, {"f": 5.0})
    h.push(0.0, {"f": 2.0})
    times, f = h.arrays(["f"])
    assert times.tolist() == [0.0] and f.tolist() == [2.0]
