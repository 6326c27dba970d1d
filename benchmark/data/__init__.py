"""The dataset on disk (format ``occbench/dataset-v1``): its files, manifest, writer, verified reader, stores and shards, and what a solver is told apart from what is true."""
