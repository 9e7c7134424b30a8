"""Geometry the rest of the library stands on, with no model in it: the camera, mask
operations, triangle-mesh surfaces and distances, and layer resolution.

``camera`` (the pinhole camera, OpenCV convention, and the canonical frame's depth axis),
``image_ops`` (mask operations through OpenCV, with scipy's results), ``surfaces`` (checked
meshes, area samples, exact point-to-surface distances), ``layers`` (the body inside every
garment, outer garments outside inner ones).
"""
