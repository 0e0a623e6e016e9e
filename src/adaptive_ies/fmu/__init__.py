"""The sampled adaptive controller as an FMI 2.0 co-simulation FMU in C (``adaptive-ies export-fmu``).

:func:`sampled_law` reads a controller's numbers, :func:`export_fmu` writes the FMU (generated C,
compiled for linux64, sources included). Neither needs FMPy; ``pip install "adaptive-ies[fmu]"``
installs FMPy to validate and run the FMU from Python. See ``docs/fmu.md``.
"""

from .export import (CFLAGS, FMUBuildError, c_source, export_fmu, export_plant_fmu, model_description,
                     plant_variables, variables)
from .law import SampledLaw, sampled_law

__all__ = ["CFLAGS", "FMUBuildError", "SampledLaw", "c_source", "export_fmu", "export_plant_fmu", "model_description",
           "plant_variables", "sampled_law", "variables"]
