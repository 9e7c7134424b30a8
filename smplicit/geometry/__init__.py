"""Geometry shared by the fitting, the meshing stage and the editors: the camera, mask
operations, layer resolution, and dressing a posed body in meshed garments.

``camera`` (the pinhole camera, OpenCV convention), ``image_ops`` (mask operations through
OpenCV, with scipy's results), ``layers`` (the body inside every garment, outer garments
outside inner ones), ``dressing`` (mesh each code, resolve the layers, pose them).
"""
