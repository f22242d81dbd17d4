"""Headless OpenGL: an EGL context (Mesa llvmpipe on CPU machines, the NVIDIA driver on GPUs)."""

from __future__ import annotations

from pathlib import Path

from vesph.errors import VesphError

SHADER_DIR = Path(__file__).parent / "shaders"
SYSTEM_PACKAGES = "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"
_INSTALL_HINT = (
    f"install Mesa's EGL/OpenGL (Debian/Ubuntu: apt-get install {SYSTEM_PACKAGES}, "
    "or run scripts/install-system-deps.sh) or an NVIDIA driver with EGL"
)


def import_moderngl():
    """The moderngl module, or a VesphError saying how to install it."""
    try:
        import moderngl
    except ImportError as e:
        raise VesphError(
            f"the renderer needs moderngl ({e}); pip install 'vesph[render]'"
        ) from None
    return moderngl


def create_context():
    """A standalone OpenGL 3.3+ context without a display: EGL first, then the default.

    Raises VesphError with the packages to install when no context can be made.
    """
    moderngl = import_moderngl()
    reasons = []
    # EGL as is (libEGL.so.1 + libGL.so.1); EGL with glvnd's GLX-free libOpenGL.so.0, for
    # machines that have an EGL driver but no libGL; then the platform's default (GLX).
    attempts = (("egl", {}), ("egl", {"libgl": "libOpenGL.so.0"}), ("default", {}))
    for backend, extra in attempts:
        kwargs = {"backend": backend, **extra} if backend != "default" else {}
        try:
            return moderngl.create_standalone_context(require=330, **kwargs)
        except Exception as e:  # noqa: BLE001 - glcontext raises bare Exceptions
            reason = f"{backend}: {str(e).strip() or type(e).__name__}"
            if reason not in reasons:
                reasons.append(reason)
    raise VesphError(f"no headless OpenGL 3.3 context ({'; '.join(reasons)}); {_INSTALL_HINT}")


def renderer_name(ctx) -> str:
    """'llvmpipe (LLVM 15.0.6, 256 bits)', 'NVIDIA H100 80GB HBM3/PCIe/SSE2', ..."""
    return str(ctx.info.get("GL_RENDERER", "unknown"))


def load_shader(name: str) -> str:
    """Shader source from shaders/, with ``#include "file.glsl"`` lines expanded."""
    lines = []
    for line in (SHADER_DIR / name).read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("#include"):
            lines.append(load_shader(stripped.split('"')[1]))
        else:
            lines.append(line)
    return "\n".join(lines) + "\n"


def program(ctx, vertex: str, fragment: str):
    """Compile and link shaders/<vertex> + shaders/<fragment>."""
    try:
        return ctx.program(vertex_shader=load_shader(vertex), fragment_shader=load_shader(fragment))
    except Exception as e:  # noqa: BLE001 - moderngl raises bare Exceptions on GLSL errors
        raise VesphError(f"shader {vertex} + {fragment} failed to build: {e}") from None
