"""Training and evaluation of the paper's velocity estimators; see the project's issue on estimators."""
