import os

from hypothesis import settings

# The renderer picks its GL platform at import; tests run headless on OSMesa unless told otherwise.
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

# Every property test draws the same examples on every run: a failure repeats, and every random
# source of the suite has a seed.
settings.register_profile("stack", derandomize=True)
settings.load_profile("stack")
