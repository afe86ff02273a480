"""The lab's commands of ``vvenv`` (registered through the entry-point group ``vvenv.commands``, see
``vvenv.cli``): name -> (module, one-line help). Nothing is imported here but the names."""

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": (
        "train.commands.demo",
        "the whole chain on a small campaign: drive, record, train, evaluate, estimate online",
    ),
    "record": (
        "train.commands.record",
        "record a campaign (or one episode with --env) to MCAP files, resumably and in parallel",
    ),
    "train": ("train.commands.train", "train the paper's FNN estimators and the baselines on recorded data"),
    "evaluate": ("train.commands.evaluate", "evaluate a trained model: report.md, report.json and PNG plots"),
    "evaluate-online": (
        "train.commands.evaluate_online",
        "drive a campaign with the controllers on the online estimates and on the truth",
    ),
    "evaluate-real": (
        "train.commands.evaluate_real",
        "score an estimator on real-car logs with GNSS-INS truth, beside vy = 0, l_r r and the textbook filter",
    ),
    "ensemble": (
        "train.commands.ensemble",
        "train the estimator ensemble, calibrate its sigma and measure the calibration on unseen cars",
    ),
    "physics-card": (
        "train.commands.physics_card",
        "each car's simulated lateral dynamics beside the single-track references (a markdown table)",
    ),
}
