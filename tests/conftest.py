import os

# The renderer picks its GL platform at import; tests run headless on OSMesa unless told otherwise.
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
