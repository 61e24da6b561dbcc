# sym2 with 300 ms of added camera latency for 20 s (frames keep their true capture time).
base: sym2
description: sym2 with frames delivered 0.3 s late (true capture time kept) from t = 8 s for 20 s.
faults:
  - {kind: camera_latency, at_s: 8, duration_s: 20, params: {latency_s: 0.3}}
