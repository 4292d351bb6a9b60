"""The MJCF scene files of pemj, shipped as package data (``pemj.mjcf``).

The folder lives at the top of the repository as ``mjcf/`` and is installed as the
package ``pemj.mjcf`` so that a plain ``pip install .`` carries the scene with it.
"""
