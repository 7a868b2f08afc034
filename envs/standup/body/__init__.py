"""The stand-up robot: ``spec`` (every physical number), ``urdf`` (generated), ``robot``."""
