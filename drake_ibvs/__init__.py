"""drake_ibvs: stereo and monocular image-based visual servoing as Drake systems.

The paper: "Image-Based Visual Servoing Control of a SCARA Robot" (stereo IBVS with an exact image
Jacobian from the disparity). Conventions: ``geometry`` (frames, units, feature order).
"""

__version__ = "0.1.0"
