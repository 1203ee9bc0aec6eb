"""Camera calibration: a ChArUco board, its detection, hand-eye (``cv2.calibrateHandEye``) and intrinsics.

Pure modules (OpenCV + numpy, no Zenoh, no simulator): :mod:`.board`, :mod:`.handeye`, :mod:`.intrinsics`.
:mod:`.sim` runs the procedure in the MuJoCo scene (harvest-sim, imported lazily); :mod:`.cli` is
``harvest calibrate``.
"""
