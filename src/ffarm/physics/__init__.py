"""The plant: true and nominal parameters, the numpy reference dynamics, the compiled kernels, the row layouts.

Pure functions and frozen parameter objects only; nothing here knows about Gymnasium.
"""
