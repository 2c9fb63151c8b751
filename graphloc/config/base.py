"""The pydantic base every configuration model shares: unknown keys are errors, values
frozen, numbers finite (a NaN or an infinity in a file is a typo, not a setting), and the
constrained number types the models use."""

import math
from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True,
                              allow_inf_nan=False)


def _not_nan(v: float) -> float:
    if math.isnan(v):
        raise ValueError("must be a number, not NaN")
    return v


Positive = Annotated[float, Field(gt=0)]  # a period, a sigma, a noise density, a rate
NonNegative = Annotated[float, Field(ge=0)]
# A gate's threshold may be infinite (robot_localization's default: no gate); its sign is
# squared away, as robot_localization does.
Threshold = Annotated[float, Field(allow_inf_nan=True), AfterValidator(_not_nan)]
Duration = Annotated[float, Field(ge=0, allow_inf_nan=True)]  # s; inf: never
