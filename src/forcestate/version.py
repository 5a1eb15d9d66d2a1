"""The version of forcestate, the one place it is written.

``pyproject.toml`` reads it from here (``[tool.setuptools.dynamic]``, without importing the
package), so the installed metadata and ``forcestate.__version__`` cannot disagree, and
neither ``import forcestate`` nor ``forcestate --version`` imports ``importlib.metadata``
(0.2-0.3 s of stdlib imports on this machine).
"""

__version__ = "0.1.0"
