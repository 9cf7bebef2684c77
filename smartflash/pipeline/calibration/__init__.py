"""Calibration: ChArUco board, camera intrinsics, LED positions from mirror poses, LED gains.

Entry points (each raises CalibrationError with a message naming the file, pose or LED):
- board.BoardSpec, printable.save_printable(path, spec, paper, dpi)
- intrinsics.calibrate_intrinsics(image_paths, board) -> Intrinsics (.save / .load)
- lights.calibrate_lights(pose_dirs, intrinsics, board, progress=None) -> LightCalibration
  (.save(path): rig-file JSON; .save_lights_txt(path, target_mm): the prototype's lights.txt)
- gains.calibrate_gains(folder, positions_mm, intrinsics, board) -> relative gains
"""
