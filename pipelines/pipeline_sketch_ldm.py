"""The sketch stages' pipelines under the module name that saved stage folders' `pipeline_sketch_ldm.py` imports.

Stage folders saved before the stages had a module each name `smoke_video.pipelines.pipeline_sketch_ldm` in
their shim; this keeps them loadable. New code imports from the per-class modules.
"""

from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import (  # noqa: F401
    OUTPUT_TYPES,
    SketchConditionedLDMPipeline,
    SketchConditionedLDMPipelineOutput,
    check_guidance_scale,
    check_num_inference_steps,
)
from smoke_video.pipelines.pipeline_sketch_to_first_frame import (  # noqa: F401
    DEFAULT_NUM_INFERENCE_STEPS,
    SketchToFirstFramePipeline,
    pooled_prompt_embeds,
    tokenize_prompts,
)
from smoke_video.pipelines.pipeline_sketch_to_stream import (  # noqa: F401
    SketchToStreamPipeline,
    SketchToStreamPipelineOutput,
)
