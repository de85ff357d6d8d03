"""Export our datasets to other ecosystems' formats: LeRobotDataset v3.0 and robomimic HDF5."""
