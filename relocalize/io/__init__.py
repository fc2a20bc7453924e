"""Log I/O: NCLT layout, MCAP (project JSON + Foxglove, ROS 2 CDR), TUM and the project's CSV files."""
