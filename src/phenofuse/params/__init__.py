"""Parameter models of every pipeline stage, one module per configuration table.

They build on :mod:`phenofuse.params.base` only and import no stage, so that
:mod:`phenofuse.config` composes them without loading OpenCV, ITK or onnxruntime, and the
stages import their parameters from here without an import cycle.
"""
