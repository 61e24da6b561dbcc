# sym2 through a damaged camera cable (the paper's hardware runs, Fig. S e): half the frames
# get garbage rows, shifted rows or swapped colour channels, and some arrive as truncated JPEG.
base: sym2
description: sym2 with 50 % of frames corrupted (noise/shifted rows, swapped channels, truncated JPEG) from t = 8 s.
faults:
  - kind: corrupt_frames
    at_s: 8
    duration_s: 60
    params:
      probability: 0.5
      modes: [noise_rows, shift_rows, swap_channels, truncate_jpeg]
      rows_fraction: 0.25
      truncate_keep_fraction: 0.5
