"""OpenGL contexts: headless EGL (Mesa llvmpipe works, no display or GPU needed) or a desktop window."""

from __future__ import annotations

from keyshapes.errors import InputError

EGL_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libgl1"


def headless_context():
    """A standalone moderngl context over EGL; one clear line naming the packages when EGL is missing."""
    import moderngl

    try:
        return moderngl.create_context(standalone=True, backend="egl", require=330)
    except Exception as exc:  # glcontext raises plain Exceptions with the loader's message
        raise InputError(
            f"cannot create a headless OpenGL context ({str(exc).splitlines()[0][:120]}); "
            f"install the EGL/GL libraries: apt-get install {EGL_PACKAGES}"
        ) from None
