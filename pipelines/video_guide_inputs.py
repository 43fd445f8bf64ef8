"""What the video stage is conditioned on, made ready for the U-Net: the first frame, ψ, the guide, the ψ colour maps.

`MotionControlVideoPipeline` inherits these. The guide is what the U-Net's first-frame channels hold for every
frame (its `first_frame_guide`): the first frame repeated ("static", PIA), carried along ψ's steady flow
("advected", `psi_advection`) or its smoke simulated under ψ guidance and buoyancy ("physics", `sim.video_guide`,
with the U-Net's recorded `physics_guide` settings). It is also where sampling starts when `strength` < 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from smoke_video.pipelines.latents import scale_latents
from smoke_video.pipelines.video_input import resize_images, rgb_to_tensor
from smoke_video.psi_advection import advect_image, flow_from_psi
from smoke_video.sim.video_guide import PhysicsGuideSettings, physics_guide_frames


class VideoGuideInputs:
    """The first frame, ψ and the guide as tensors at the video's size (see the module docstring)."""

    def prepare_first_frame(self, first_frame: Any, batch_size: int, height: int, width: int) -> torch.Tensor:
        """First frame (PIL / array / tensor, see `video_input`) -> `(B, 3, H, W)` float32 in [0, 1], on the CPU."""
        image = rgb_to_tensor(first_frame, "first_frame", sequence_axis="batch")
        image = image.unsqueeze(0) if image.ndim == 3 else image  # (N, 3, H, W)
        if image.ndim != 4 or image.shape[0] not in (1, batch_size):
            raise ValueError(
                f"first_frame: expected one image or {batch_size} (one per prompt), got shape {tuple(image.shape)}"
            )
        return resize_images(image, height, width).expand(batch_size, -1, -1, -1).float()

    def encode_first_frame(self, image: torch.Tensor, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
        """`prepare_first_frame`'s `(B, 3, H, W)` in [0, 1] -> scaled VAE latent means `(B, C, h, w)`."""
        image = (2.0 * image - 1.0).to(device=device, dtype=self.vae.dtype)
        latents = self.vae.encode(image).latent_dist.mode()  # the mean: a deterministic condition
        return scale_latents(self.vae, latents).to(dtype)

    def prepare_psi_field(self, psi: Any, batch_size: int, height: int, width: int) -> torch.Tensor:
        """The physical stream function(s) -> `(B, H, W)` float32 on the CPU, at the video's size.

        ψ is velocity x cells: resized to a grid k times finer, its values grow k-fold (flows in pixels are kept).
        """
        if psi is None:
            guide = getattr(self.unet.config, "first_frame_guide", "static")
            raise ValueError(
                f"psi: expected the stream function (B, H, W) for this call (the U-Net's "
                f"first_frame_guide={guide!r}, or noise_warp), got None"
            )
        if not isinstance(psi, (torch.Tensor, np.ndarray)):
            raise ValueError(
                f"psi: expected a stream function (B, H, W) as a torch.Tensor or NumPy array, got {type(psi).__name__}"
            )
        field = torch.as_tensor(psi).detach().float().cpu()
        field = field[None] if field.ndim == 2 else field[:, 0] if field.ndim == 4 and field.shape[1] == 1 else field
        batches = "1" if batch_size == 1 else f"1 or {batch_size}"
        if field.ndim != 3 or field.shape[0] not in (1, batch_size):
            raise ValueError(f"psi: expected a stream function (B, H, W) with B = {batches}, got {tuple(psi.shape)}")
        if not bool(torch.isfinite(field).all()):
            raise ValueError("psi: expected finite values, got NaN or Inf")
        h, w = field.shape[-2:]
        if (h, w) != (height, width):
            if abs(height / h - width / w) > 0.01 * max(height / h, width / w):
                raise ValueError(f"psi: expected the video's aspect ratio, got {h}x{w} for a {height}x{width} video")
            field = F.interpolate(field[:, None], size=(height, width), mode="bilinear", align_corners=False)[:, 0]
            field = field * (height / h) * (width / w)
        return field.expand(batch_size, -1, -1)

    def physics_guide_settings(self) -> PhysicsGuideSettings:
        """The U-Net's recorded physics-guide settings (`physics_guide`; the defaults where none are recorded)."""
        return PhysicsGuideSettings.from_dict(dict(getattr(self.unet.config, "physics_guide", None) or {}))

    def pixels_per_frame(self) -> float:
        """Pixels a frame of the guide moves per unit of ψ's flow: the advected guide's `guide_frames_per_unit`, the
        physics guide's simulator steps per frame (dt = 1)."""
        if getattr(self.unet.config, "first_frame_guide", "static") == "physics":
            return float(self.physics_guide_settings().steps_per_frame)
        return float(getattr(self.unet.config, "guide_frames_per_unit", 1.0))

    def guide_frames(
        self, image: torch.Tensor, psi_field: torch.Tensor | None, num_frames: int, scale: float
    ) -> torch.Tensor:
        """The guide the U-Net was trained with, `(B, F, 3, H, W)` in [-1, 1] (frame 0 = the first frame):

        "static" (or `scale` 0): the first frame repeated; "advected": carried along `scale` x ψ's steady flow
        (`psi_advection`); "physics": its smoke simulated under the guidance of `scale` x ψ and buoyancy
        (`sim.video_guide`, the U-Net's `physics_guide` settings).
        """
        guide = getattr(self.unet.config, "first_frame_guide", "static")
        if guide == "static" or scale == 0.0:
            return (image * 2.0 - 1.0)[:, None].expand(-1, num_frames, -1, -1, -1)
        if guide == "advected":
            flow = flow_from_psi(psi_field)  # (B, H, W, 2)
            frames = advect_image(image * 2.0 - 1.0, flow, num_frames, self.pixels_per_frame() * float(scale))
            return frames.permute(0, 2, 1, 3, 4).clamp(-1.0, 1.0)  # (B, F, 3, H, W)
        settings = self.physics_guide_settings()
        videos = [
            physics_guide_frames(frame.permute(1, 2, 0).numpy(), field.numpy() * float(scale), num_frames, settings)
            for frame, field in zip(image, psi_field)
        ]  # each (F, H, W, 3) in [0, 1]
        return torch.from_numpy(np.stack(videos)).permute(0, 1, 4, 2, 3) * 2.0 - 1.0

    def prepare_psi_images(
        self, psi_images: Any, batch_size: int, num_frames: int, height: int, width: int, device: torch.device
    ) -> torch.Tensor:
        """ψ colour map(s) -> `(B, 3, F, H, W)` in [0, 1] with F = `num_frames`, or `(B, 3, H, W)`: one for all frames.

        An OMCM trained on sketches (`condition="sketch"`, one input channel) gets `(B, 1, F, H, W)`: gray inputs
        (one-channel tensors, 2-D arrays, PIL images) are taken as they are, RGB ones are averaged to gray.
        """
        channels = self.motion_control_adapter.config.in_channels
        if channels == 1 and isinstance(psi_images, torch.Tensor) and psi_images.ndim in (3, 4, 5):
            axis = 0 if psi_images.ndim == 3 else 1
            if psi_images.shape[axis] == 1:
                psi_images = psi_images.repeat_interleave(3, dim=axis)  # gray -> RGB for the shared input rules
        images = rgb_to_tensor(psi_images, "psi_images", sequence_axis="frames")
        if images.ndim == 3:  # (3, H, W): one image for every frame
            images = images[None, :, None]
        elif images.ndim == 4 and isinstance(psi_images, torch.Tensor):  # (B, 3, H, W)
            images = images[:, :, None]
        elif images.ndim == 4:  # (3, F, H, W) from an array or a list of PIL frames
            images = images[None]
        batch, _, frames = images.shape[:3]  # (B, 3, F, H, W)
        if frames not in (1, num_frames) or batch not in (1, batch_size):
            raise ValueError(
                f"psi_images: expected (B, 3, F, H, W) with B in {{1, {batch_size}}} and F in {{1, {num_frames}}}, "
                f"got {tuple(images.shape)}"
            )
        images = resize_images(images, height, width)
        if channels == 1:
            images = images.mean(dim=1, keepdim=True)  # (B, 1, F, H, W)
        images = images.expand(batch_size, -1, -1, -1, -1)
        images = images[:, :, 0] if frames == 1 else images  # one image for every frame: (B, C, H, W)
        return images.to(device=device, dtype=self.motion_control_adapter.dtype)
