"""The daemon and its tools: the only package that imports zenoh."""
