"""smoke-video: sketch-guided smoke video generation with diffusers and a 2D smoke simulator.

Nothing heavy is imported here; import the sub-packages you need
(`smoke_video.sim`, `smoke_video.pipelines`, `smoke_video.eval`, `smoke_video.train`).
"""

__version__ = "0.1.0"
