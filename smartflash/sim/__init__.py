"""The simulated physical world (DESIGN.md "sim"): an independent forward model of the rig.

camera_model  pinhole + radial distortion, sensor (exposure, gain, shot/read noise,
              saturation), sRGB/JPEG and 16-bit linear encoders
simrig        the LED ring as near point lights (positions, gains, cos^mu emission)
scenes        posed analytic objects (sphere, labelled cylinder) and the Scene interface
heightfield   height-field objects (paper folds, engraved plate, blocks) with cast shadows
backdrop      a matte wall behind the sphere or can that catches their shadows
library       the named scenes; render: the radiometric renderer and exact ground truth
camera        SimulatedCamera: the Camera protocol, exposing whichever LEDs are on
session       `simulate render` folders; gallery: example renders of every scene

Nothing outside `sim` imports it; it never imports the pipeline (no solver equations here).
"""
