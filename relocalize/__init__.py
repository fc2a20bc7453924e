"""relocalize: learned relocalization fused with odometry in a factor graph.

Importing the package has no side effects: no logging configuration, no files written.
"""

__version__ = "0.1.0"
