"""The vehicle an estimator takes is validated once, with one error type, wherever it comes from (a params.json
for vvenv estimate, a dict or a catalog car for OnlineEstimator, the compiled step, the C export, the filter)."""

import json

import pytest

from vvenv.errors import InvalidParameterError, LogError, VehicleError
from vvenv.estimation import OnlineEstimator, load_estimator
from vvenv.estimation.backends import make_estimator
from vvenv.estimation.c_export import c_source
from vvenv.estimation.vehicle_file import vehicle_params
from vvenv.simulator.vehicles import get_vehicle


@pytest.mark.parametrize(
    "change, words",
    [({"tire_radius": 33.0}, "tire_radius = 33 m is outside the range"), ({"mass": "1500"}, "mass must be a positive")],
    ids=["radius_in_cm", "mass_as_text"],
)
def test_every_loader_refuses_a_bad_car_with_the_same_error(change, words, tmp_path):
    """A radius in cm or a mass as text: the params.json reader, OnlineEstimator, the compiled step, the filter and
    the C export all raise VehicleError (an InvalidParameterError and a LogError: callers catching either still
    catch it) with the same words."""
    car = get_vehicle("midsize_sedan").to_dict() | change
    (tmp_path / "car.json").write_text(json.dumps(car))
    artifact = load_estimator("fnn")
    loaders = {
        "params.json": lambda: vehicle_params(tmp_path / "car.json"),
        "OnlineEstimator": lambda: OnlineEstimator(artifact, car),
        "make_estimator": lambda: make_estimator(artifact, car),
        "filter": lambda: make_estimator("kf", car),
        "C export": lambda: c_source(artifact, car),
    }
    for name, load in loaders.items():
        with pytest.raises(VehicleError, match=words) as caught:
            load()
        assert isinstance(caught.value, InvalidParameterError) and isinstance(caught.value, LogError), name


def test_the_envs_estimators_read_one_estimator_vehicle_and_never_the_simulators_stiffness():
    """gym.make(..., estimator=...) on a catalog car: every model's estimator holds one ``EstimatorVehicle`` with no
    stiffness given, and the models that need an axle stiffness start from the per-load prior, 15 /rad times each
    axle's static load (computed here from m, l_f, l_r), not the simulator's true effective stiffness, which
    differs from it by more than 10 % on this car (so the check can tell the two apart)."""
    import gymnasium as gym

    import vvenv  # noqa: F401 (registers the envs)
    from vvenv.estimation.vehicle import EstimatorVehicle
    from vvenv.simulator.analysis import effective_axle_stiffness

    env = gym.make("vvenv/SineSteer-v0", vehicle="equinox", estimator="physics", estimator_backend="numpy")
    env.reset(seed=0)
    car = env.unwrapped.vehicle
    load = 15.0 * car.mass * 9.81 / (car.lf + car.lr)
    prior = (load * car.lr, load * car.lf)
    truth = effective_axle_stiffness(car, "dry")
    assert min(abs(t / p - 1.0) for t, p in zip(truth, prior, strict=True)) > 0.10
    physics = env.get_wrapper_attr("estimator")
    assert isinstance(physics.vehicle, EstimatorVehicle) and not physics.vehicle.stiffness_given
    assert physics.stiffness.source == "identified"
    assert (1.0 / physics.identifier.rls.theta0[0], 1.0 / physics.identifier.rls.theta0[1]) == pytest.approx(
        prior[::-1], rel=1e-12
    )
    env.close()
    for model in ("kf", "default", "fnn"):
        env = gym.make("vvenv/SineSteer-v0", vehicle="equinox", estimator=model, estimator_backend="numpy")
        env.reset(seed=0)
        estimator = env.get_wrapper_attr("estimator")
        assert isinstance(estimator.vehicle, EstimatorVehicle) and not estimator.vehicle.stiffness_given, model
        if model == "kf":
            assert estimator.kf.stiffness == pytest.approx(prior, rel=1e-12)
        if model == "default":  # the rear-axle filter: its C_r starts at the rear axle's prior
            assert 1.0 / estimator.kf.car["theta0"] == pytest.approx(prior[1], rel=1e-12)
        env.close()
