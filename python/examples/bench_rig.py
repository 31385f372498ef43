"""What a rig pays per frame from Python: ``Servo.step`` and ``Tracker.update_window`` /
``Tracker.update`` (µs per call, medians of repeated batches, all in this one process).

    python python/examples/bench_rig.py [--json]

The same figures from Rust are ``servo_step_us`` and ``tracker_update_window_us`` of
``smc-servo bench``.
"""

import argparse
import json
import statistics
import time

import numpy as np

import smc_servo


def per_call_us(f, calls, repeats=15):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sc = smc_servo.Scenario.builtin("paper")
    # The paper's ideal run's measurements, replayed into a fresh servo each batch.
    run = smc_servo.run(sc, measurement="ideal")
    ts = [float(t) for t in run.log["t"]]
    ys = [(float(a), float(b)) for a, b in zip(run.log["y1"], run.log["y2"])]

    def replay():
        s = smc_servo.Servo(sc)
        for t, y in zip(ts, ys):
            s.step(t, y)

    figures = {"servo_step_us": per_call_us(replay, len(ts))}
    with smc_servo.Renderer(sc) as r:
        frame = np.ascontiguousarray(r.render(noise=4.0)[..., :3])
    tracker = smc_servo.Tracker.for_scenario(sc)
    tracker.update(frame)
    x, y, w, h = tracker.next_window
    window = frame[y : y + h, x : x + w]

    def windows(n=200):
        for _ in range(n):
            tracker.update_window(window, (x, y))

    def frames(n=200):
        for _ in range(n):
            tracker.update(frame)

    figures["tracker_update_window_us"] = per_call_us(windows, 200)
    figures["tracker_update_frame_us"] = per_call_us(frames, 200)
    # A whole-frame search (the first frame, and after a loss).
    def acquire(n=20):
        for _ in range(n):
            smc_servo.Tracker.for_scenario(sc).update(frame)

    figures["tracker_acquire_frame_us"] = per_call_us(acquire, 20, repeats=5)
    if args.json:
        print(json.dumps(figures))
    else:
        for k, v in figures.items():
            print(f"{k:28} {v:10.2f}")


if __name__ == "__main__":
    main()
