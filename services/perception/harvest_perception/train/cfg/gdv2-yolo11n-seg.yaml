# gdv2-yolo11n-seg
# Table I row GD-v2 of the GDA-YOLO11 paper. G-v3 (two GAMs, SPPF k7) + deep head.
# Built by harvest_perception.train (GAM is registered on ultralytics.nn.tasks); n scale only, because a GAM row
# gives its channel count literally (Ultralytics passes an unknown module's arguments verbatim).

nc: 1 # citrus
scale: n
scales:
  # [depth, width, max_channels]
  n: [0.50, 0.25, 1024]

backbone:
  # [from, repeats, module, args]
  - [-1, 1, Conv, [64, 3, 2]] # 0-P1/2
  - [-1, 1, Conv, [128, 3, 2]] # 1-P2/4
  - [-1, 2, C3k2, [256, False, 0.25]]
  - [-1, 1, Conv, [256, 3, 2]] # 3-P3/8
  - [-1, 2, C3k2, [512, False, 0.25]]
  - [-1, 1, Conv, [512, 3, 2]] # 5-P4/16
  - [-1, 2, C3k2, [512, True]]
  - [-1, 1, Conv, [1024, 3, 2]] # 7-P5/32
  - [-1, 2, C3k2, [1024, True]]
  - [-1, 1, SPPF, [1024, 7]] # 9 SPPF kernel 7
  - [-1, 1, GAM, [256]] # 10 GAM replacing C2PSA (256 channels at the n scale)

head:
  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 2, C3k2, [512, False]] # 13

  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 2, C3k2, [256, False]] # 16 (P3/8-small)

  - [-1, 1, Conv, [256, 3, 2]]
  - [[-1, 13], 1, Concat, [1]] # cat head P4
  - [-1, 2, C3k2, [512, False]] # 19 (P4/16-medium)

  - [-1, 1, Conv, [512, 3, 2]]
  - [[-1, 10], 1, Concat, [1]] # cat head P5
  - [-1, 2, C3k2, [1024, True]] # 22 (P5/32-large)
  - [-1, 1, GAM, [256]] # 23 GAM at the end of the neck (P5, 256 channels at the n scale)

  - [[16, 19, 23], 1, Segment, [nc, 64, 512]] # Segment(P3, P4, P5) deep head: 64 mask coefficients, proto 512 (x0.25 width = 128 channels); see docs/model.md
