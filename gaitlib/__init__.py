"""gaitlib: the shared library behind the gait-model study's notebooks.

Importing the package imports nothing heavy (no TensorFlow), so that
``from gaitlib import controller`` works on a machine without TensorFlow.
"""

__version__ = "0.1.0"
