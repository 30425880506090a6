"""gaitlib: the shared library behind the gait-model study's notebooks.

Importing the package imports nothing heavy (no TensorFlow), so that
``from gaitlib.deploy import controller`` works on a machine without TensorFlow.
"""

import os

# TensorFlow's C++ start-up chatter buries notebook output; errors still show.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

__version__ = "0.1.0"
