"""Rig calibration from board images: detection, intrinsics, extrinsic init, bundle adjustment.

The entry point is :func:`jaxpose.calib.pipeline.calibrate_session`; the pure JAX core is
:mod:`jaxpose.calib.bundle`.
"""
