"""The version of triaxds, in a module of its own so that any module can read it without importing the
package's face (``triaxds/__init__.py``) and what that imports."""

__version__ = "0.1.0"
