"""A scene's lens point-spread function as the scene file states it (``camera.optics``):
validated here, applied to the radiance layers by :mod:`benchmark.render.optics`."""
from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

_PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class Psf(_Strict):
    core_sigma_px: Annotated[float, Field(ge=0, le=50, allow_inf_nan=False)] = 0.0
    glare_fraction: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = 0.0
    glare_scale_px: _PosFloat = 3.0
    glare_exponent: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 3.0
    glare_radius_px: Annotated[float, Field(ge=1, le=5000, allow_inf_nan=False)] = 400.0


class Optics(_Strict):
    """``camera.optics``: the lens beyond the pinhole (its distortion is ``camera.distortion``)."""

    psf: Psf = Psf()
