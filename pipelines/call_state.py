"""What a pipeline exposes about the call it is running, as diffusers' pipelines do: `guidance_scale`,
`do_classifier_free_guidance` (a weight above 1 runs the U-Net on the unconditional input too) and
`num_timesteps`, for callbacks (`callback_on_step_end`) to read."""

from __future__ import annotations


class CallStateMixin:
    """`_guidance_scale` (1 = no guidance until a call sets it) and `_num_timesteps` are set by `__call__`."""

    _guidance_scale: float = 1.0
    _num_timesteps: int = 0

    @property
    def guidance_scale(self) -> float:
        return self._guidance_scale

    @property
    def do_classifier_free_guidance(self) -> bool:
        return self._guidance_scale > 1.0

    @property
    def num_timesteps(self) -> int:
        return self._num_timesteps
