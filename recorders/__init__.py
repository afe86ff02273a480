"""Episode recorders (MCAP) and the dataset builder; see the project's issue on recording."""
