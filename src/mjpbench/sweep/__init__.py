"""Sweeps: grids of runs from TOML specs or CLI options, executed resumably into a results store."""
