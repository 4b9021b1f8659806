"""Stage 4, image: the OpenGL platform and renderers, frames of a scene, mp4 video."""

from __future__ import annotations

from .gl import (  # noqa: F401
    GL_PLATFORMS,
    GL_PLATFORM_ENV,
    RenderPlatformWarning,
    gl_platform,
    import_pyrender,
    current_renderer,
    check_not_forked,
)
from .render import (  # noqa: F401
    RenderObject,
    MaterialAppearance,
    MATERIAL_APPEARANCE,
    TEXTURELESS_COLOR_SRGB,
    SCENERY_COLOR_SRGB,
    APPEARANCES,
    RenderError,
    camera_pose,
    frame_times_s,
    interpolate_poses,
    project_points,
    render_frames,
)
from .video import (  # noqa: F401
    AAC_SAMPLE_RATES_HZ,
    write_video,
)

__all__ = [
    "GL_PLATFORMS",
    "GL_PLATFORM_ENV",
    "RenderPlatformWarning",
    "gl_platform",
    "import_pyrender",
    "current_renderer",
    "check_not_forked",
    "RenderObject",
    "MaterialAppearance",
    "MATERIAL_APPEARANCE",
    "TEXTURELESS_COLOR_SRGB",
    "SCENERY_COLOR_SRGB",
    "APPEARANCES",
    "RenderError",
    "camera_pose",
    "frame_times_s",
    "interpolate_poses",
    "project_points",
    "render_frames",
    "AAC_SAMPLE_RATES_HZ",
    "write_video",
]
