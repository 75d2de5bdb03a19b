"""Training of the bundled ear detector (optional extra ``phenofuse[train]``: torch).

Nothing here is imported by the pipeline; inference runs on the exported ONNX file through
:mod:`phenofuse.ears.onnx_yolo`.
"""
