"""Every pipeline step, declared once, in the order the runner executes them.

One module per step, holding only glue: it fetches images and earlier products from the
:class:`~phenofuse.pipeline.framework.StepContext`, calls pure stage functions and returns a
:class:`~phenofuse.pipeline.framework.StepOutput`.  To add a step, write its module here and
add its ``STEP`` to :data:`STEPS` (see ``docs/architecture.md``).
"""

from __future__ import annotations

from phenofuse.pipeline.framework import Step
from phenofuse.pipeline.steps import brf, ears, organs, panel, plant, register, stereo, traits

#: The pipeline, in execution order.
STEPS: tuple[Step, ...] = (
    stereo.STEP,
    ears.STEP,
    register.STEP,
    plant.STEP,
    panel.STEP,
    brf.STEP,
    organs.STEP,
    traits.STEP,
)


def step_by_name(name: str, steps: tuple[Step, ...] = STEPS) -> Step:
    """The declared step of that name (raises KeyError listing the names)."""
    for s in steps:
        if s.name == name:
            return s
    raise KeyError(f"unknown step {name!r}; steps: {', '.join(s.name for s in steps)}")
