"""Headless OpenGL contexts: OSMesa first, EGL (surfaceless Mesa) when OSMesa is missing.

PyOpenGL binds its platform once, at the first ``import OpenGL.GL``, from ``PYOPENGL_PLATFORM``.
``choose_backend`` decides from an environment mapping passed in (so a test can check the choice
without touching the process), and ``create_context`` sets the variable before PyOpenGL loads.
Mesa 25.1 and later no longer ship OSMesa; there EGL is the one that works.
"""

from __future__ import annotations

import abc
import ctypes
import ctypes.util
import os
import sys
from collections.abc import Callable, Mapping
from typing import Any

from stack.sim_dart.exceptions import GLBackendError

LIBRARIES: dict[str, str] = {"osmesa": "OSMesa", "egl": "EGL"}
"""Backend name -> the shared library it loads (``libOSMesa.so``, ``libEGL.so``)."""

PREFERENCE: tuple[str, ...] = ("osmesa", "egl")
"""Order in which backends are tried when the environment names none."""

FIXES = (
    "install OSMesa (`apt-get install libosmesa6`, Mesa before 25.1) and run with PYOPENGL_PLATFORM=osmesa, "
    "or install EGL with Mesa's drivers (`apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri`) "
    "and run with PYOPENGL_PLATFORM=egl"
)

_PLATFORM_CLASSES = {"osmesa": "OSMesaPlatform", "egl": "EGLPlatform"}


def backend_available(
    name: str, find_library: Callable[[str], str | None] = ctypes.util.find_library
) -> bool:
    """Whether the shared library of backend ``name`` can be found."""
    return find_library(LIBRARIES[name]) is not None


def choose_backend(
    environ: Mapping[str, str] | None = None,
    requested: str | None = None,
    find_library: Callable[[str], str | None] = ctypes.util.find_library,
) -> str:
    """The headless backend to use: ``"osmesa"`` or ``"egl"``.

    Args:
        environ: the environment to read ``PYOPENGL_PLATFORM`` from (default ``os.environ``).
        requested: a backend asked for by configuration; it overrides the environment.
        find_library: how to look a shared library up (injectable for tests).

    A requested backend whose library is missing falls back to the other one, so that
    ``PYOPENGL_PLATFORM=osmesa`` keeps working on a Mesa without OSMesa.

    Raises:
        GLBackendError: when the request names no headless backend, or no backend is installed;
            the message names both fixes.
    """
    environ = os.environ if environ is None else environ
    wanted = (requested or environ.get("PYOPENGL_PLATFORM") or "").strip().lower()
    if wanted and wanted not in LIBRARIES:
        raise GLBackendError(
            f"PYOPENGL_PLATFORM={wanted!r} is not a headless backend; the renderer runs with "
            f"'osmesa' or 'egl': unset it or set one of those"
        )
    order = (wanted, *(name for name in PREFERENCE if name != wanted)) if wanted else PREFERENCE
    for name in order:
        if backend_available(name, find_library):
            return name
    raise GLBackendError(f"no headless OpenGL backend found (neither libOSMesa nor libEGL); {FIXES}")


def _select_platform(name: str) -> None:
    """Make PyOpenGL load platform ``name``, or fail clearly if it already loaded another."""
    platform_module = sys.modules.get("OpenGL.platform")
    if platform_module is None:
        os.environ["PYOPENGL_PLATFORM"] = name
        import OpenGL

        if name == "egl":
            # PyOpenGL's EGL wrappers only import with error checking on; load them first.
            import OpenGL.EGL
        # Error checks after every GL call cost more than the drawing; the renderer checks itself.
        OpenGL.ERROR_CHECKING = False
        return
    loaded = type(platform_module.PLATFORM).__name__
    if loaded != _PLATFORM_CLASSES[name]:
        raise GLBackendError(
            f"PyOpenGL was already imported with platform {loaded}, but the renderer needs {name}; "
            f"set PYOPENGL_PLATFORM={name} before anything imports OpenGL, or create the renderer first"
        )


def bare_function(function: Any, restype: Any, *argtypes: Any) -> Any:
    """PyOpenGL's raw entry point ``function`` as a bare ctypes function ``restype(*argtypes)``.

    PyOpenGL passes every array argument of its raw functions through a converter (about a
    microsecond a call); code that calls a function every frame takes ready ``c_void_p`` pointers
    instead. An entry point PyOpenGL resolves at its first call (most beyond GL 1.1) is resolved
    now, so a context must be current.

    Raises:
        GLBackendError: when the driver lacks the entry point.
    """
    load = getattr(function, "load", None)
    if load is not None:
        function = load()
        if function is None:
            raise GLBackendError(f"the OpenGL driver lacks an entry point the renderer needs; {FIXES}")
    address = _address(function)
    if address is None:
        raise GLBackendError(f"the OpenGL driver lacks an entry point the renderer needs; {FIXES}")
    return ctypes.CFUNCTYPE(restype, *argtypes)(address)


def _address(pointer: Any) -> int | None:
    return ctypes.cast(pointer, ctypes.c_void_p).value


class GLContext(abc.ABC):
    """A current OpenGL 3.3 core context with no window; drawing goes to framebuffer objects."""

    name: str = ""
    _context: Any = None
    """The backend's context handle; None (or NULL) once closed."""

    @property
    def closed(self) -> bool:
        """Whether ``close`` released the context (or it was never created)."""
        return not self._context

    @abc.abstractmethod
    def make_current(self) -> None:
        """Make this context current on the calling thread."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the context."""


class OSMesaContext(GLContext):
    """Mesa's off-screen software context (llvmpipe)."""

    name = "osmesa"

    def __init__(self) -> None:
        from OpenGL import GL, arrays, osmesa

        attributes = [
            osmesa.OSMESA_FORMAT,
            osmesa.OSMESA_RGBA,
            osmesa.OSMESA_DEPTH_BITS,
            24,
            osmesa.OSMESA_PROFILE,
            osmesa.OSMESA_CORE_PROFILE,
            osmesa.OSMESA_CONTEXT_MAJOR_VERSION,
            3,
            osmesa.OSMESA_CONTEXT_MINOR_VERSION,
            3,
            0,
        ]
        self._context = osmesa.OSMesaCreateContextAttribs(attributes, None)
        if not self._context:
            raise GLBackendError(f"OSMesa could not create an OpenGL 3.3 core context; {FIXES}")
        # OSMesa needs a default framebuffer to be current; the renderer draws into its own FBOs.
        self._buffer = arrays.GLubyteArray.zeros((1, 1, 4))
        self._gl = GL
        self._osmesa = osmesa
        # Every frame asks for the context; one that is current already costs a cheap query only.
        self._current = bare_function(osmesa.OSMesaGetCurrentContext, ctypes.c_void_p)
        self._address = _address(self._context)
        self.make_current()

    def make_current(self) -> None:
        if self._address is not None and self._current() == self._address:
            return
        if not self._osmesa.OSMesaMakeCurrent(self._context, self._buffer, self._gl.GL_UNSIGNED_BYTE, 1, 1):
            raise GLBackendError("OSMesaMakeCurrent failed")

    def close(self) -> None:
        if self._context:
            self._osmesa.OSMesaDestroyContext(self._context)
            self._context = None
            self._address = None


EGL_PLATFORM_SURFACELESS_MESA = 0x31DD


class EGLContext(GLContext):
    """EGL without a surface, on Mesa's surfaceless platform (or the default display)."""

    name = "egl"

    def __init__(self) -> None:
        from OpenGL import EGL

        self._egl = EGL
        self._display = self._open_display()
        config_attributes = [
            EGL.EGL_SURFACE_TYPE,
            EGL.EGL_PBUFFER_BIT,
            EGL.EGL_RED_SIZE,
            8,
            EGL.EGL_GREEN_SIZE,
            8,
            EGL.EGL_BLUE_SIZE,
            8,
            EGL.EGL_ALPHA_SIZE,
            8,
            EGL.EGL_DEPTH_SIZE,
            24,
            EGL.EGL_RENDERABLE_TYPE,
            EGL.EGL_OPENGL_BIT,
            EGL.EGL_NONE,
        ]
        config = EGL.EGLConfig()
        count = EGL.EGLint()
        chosen = EGL.eglChooseConfig(
            self._display, (EGL.EGLint * len(config_attributes))(*config_attributes), config, 1, count
        )
        if not chosen or count.value < 1:
            raise GLBackendError(f"EGL has no OpenGL configuration on this display; {FIXES}")
        if not EGL.eglBindAPI(EGL.EGL_OPENGL_API):
            raise GLBackendError(f"EGL cannot bind the desktop OpenGL API; {FIXES}")
        context_attributes = [
            EGL.EGL_CONTEXT_MAJOR_VERSION,
            3,
            EGL.EGL_CONTEXT_MINOR_VERSION,
            3,
            EGL.EGL_CONTEXT_OPENGL_PROFILE_MASK,
            EGL.EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
            EGL.EGL_NONE,
        ]
        self._context = EGL.eglCreateContext(
            self._display,
            config,
            EGL.EGL_NO_CONTEXT,
            (EGL.EGLint * len(context_attributes))(*context_attributes),
        )
        if not self._context:
            raise GLBackendError(f"EGL could not create an OpenGL 3.3 core context; {FIXES}")
        self._current = bare_function(EGL.eglGetCurrentContext, ctypes.c_void_p)
        self._address = _address(self._context)
        self.make_current()

    def _open_display(self) -> Any:
        egl = self._egl
        candidates = []
        try:
            candidates.append(
                egl.eglGetPlatformDisplayEXT(EGL_PLATFORM_SURFACELESS_MESA, egl.EGL_DEFAULT_DISPLAY, None)
            )
        except (AttributeError, egl.EGLError, ctypes.ArgumentError):
            pass
        candidates.append(egl.eglGetDisplay(egl.EGL_DEFAULT_DISPLAY))
        for display in candidates:
            if not display:
                continue
            major, minor = egl.EGLint(), egl.EGLint()
            try:
                if egl.eglInitialize(display, ctypes.pointer(major), ctypes.pointer(minor)):
                    return display
            except egl.EGLError:
                continue
        raise GLBackendError(f"EGL found no display (surfaceless or default); {FIXES}")

    def make_current(self) -> None:
        if self._address is not None and self._current() == self._address:
            return
        egl = self._egl
        if not egl.eglMakeCurrent(self._display, egl.EGL_NO_SURFACE, egl.EGL_NO_SURFACE, self._context):
            raise GLBackendError("eglMakeCurrent failed; the driver needs EGL_KHR_surfaceless_context")

    def close(self) -> None:
        if self._context:
            egl = self._egl
            egl.eglMakeCurrent(self._display, egl.EGL_NO_SURFACE, egl.EGL_NO_SURFACE, egl.EGL_NO_CONTEXT)
            egl.eglDestroyContext(self._display, self._context)
            self._context = None
            self._address = None


BACKENDS: dict[str, Callable[[], GLContext]] = {"osmesa": OSMesaContext, "egl": EGLContext}
"""Backend name -> context class."""


def create_context(backend: str | None = None, environ: Mapping[str, str] | None = None) -> GLContext:
    """A current headless context on ``backend``, or on the one ``choose_backend`` picks.

    Raises:
        GLBackendError: when no backend loads; the message names both fixes.
    """
    name = choose_backend(environ, requested=backend)
    _select_platform(name)
    # llvmpipe's worker threads do not survive fork(): a process that has rendered would hang its
    # forked children (vector envs) at their first frame. One thread renders small frames as fast.
    os.environ.setdefault("LP_NUM_THREADS", "0")
    try:
        return BACKENDS[name]()
    except GLBackendError:
        raise
    except Exception as error:  # PyOpenGL raises a zoo of loader errors for a missing driver.
        raise GLBackendError(f"the {name} backend failed to start ({error}); {FIXES}") from error
