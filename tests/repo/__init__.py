"""The repository as a whole: the layer contracts and module sizes, the shipped settings files, the benchmark table."""
