#!/usr/bin/env python3
"""CARLA's client library on the same map work as `indrive map bench`, for the ratio.

Usage: carla_map_peer.py MAP.xodr REPEATS QUERIES
Prints one JSON line: load_ms (median of carla.Map(name, xodr) + generate_waypoints(2.0)),
load_only_ms (carla.Map alone), project_us (mean get_waypoint(project_to_road=True) over
QUERIES points within 3 m of lane centres).
"""
import json, random, statistics, sys, time

import carla


def main():
    path, repeats, queries = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    xodr = open(path).read()
    loads, load_only = [], []
    m = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        m = carla.Map("bench", xodr)
        t1 = time.perf_counter()
        wps = m.generate_waypoints(2.0)
        t2 = time.perf_counter()
        load_only.append((t1 - t0) * 1e3)
        loads.append((t2 - t0) * 1e3)
    rng = random.Random(0)
    pts = []
    for _ in range(queries):
        w = rng.choice(wps).transform.location
        pts.append(carla.Location(w.x + rng.uniform(-3, 3), w.y + rng.uniform(-3, 3), 0.0))
    driving = carla.LaneType.Driving
    t0 = time.perf_counter()
    for p in pts:
        m.get_waypoint(p, project_to_road=True, lane_type=driving)
    dt = time.perf_counter() - t0
    print(json.dumps({"load_ms": statistics.median(loads), "load_only_ms": statistics.median(load_only),
                      "project_us": dt / queries * 1e6}))


if __name__ == "__main__":
    main()
