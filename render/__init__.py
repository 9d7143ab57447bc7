"""moderngl rendering of blendshape models (EGL headless or a window)."""
