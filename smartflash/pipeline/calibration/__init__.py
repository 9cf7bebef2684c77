"""Calibration: ChArUco board, camera intrinsics, LED positions from mirror poses, LED beams.

Entry points (each raises CalibrationError with a message naming the file, pose or LED):
- board.BoardSpec, printable.save_printable(path, spec, paper, dpi)
- intrinsics.calibrate_intrinsics(image_paths, board) -> Intrinsics (.save / .load)
- lights.calibrate_lights(pose_dirs, intrinsics, board, progress=None) -> LightCalibration
  (.save(path): rig-file JSON; .save_lights_txt(path, target_mm): the prototype's lights.txt)
- beams.calibrate_beams(folder, positions_mm, intrinsics, board) -> BeamFit: each LED's
  axis, mu and gain from the white card (.apply(rig) writes them into a calibration)
"""
