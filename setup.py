"""Builds the compiled part of the package, ``stack.bus._fastpath``; everything else is in pyproject.toml.

The module is optional: without a C compiler and the Python headers the install goes on and the bus
codecs run their Python implementation (slower per sample, the same bytes and values).
"""

import numpy
from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "stack.bus._fastpath",
            sources=["stack/bus/_fastpath.c"],
            include_dirs=[numpy.get_include()],
            optional=True,
        )
    ]
)
