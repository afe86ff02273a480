"""The two networks of an estimator as one ONNX graph (features in, velocities out), for runtimes and
toolchains that take ONNX; the causal filter and the feature equations stay with the caller (or in the C export).
Each network is read off its ``Head`` (scaling, clip, mirror, prior), as every backend reads it."""

from __future__ import annotations

import json
import math

import numpy as np

import vvenv
from vvenv.errors import InvalidParameterError
from vvenv.estimation.c_export import ExportError, _artifact_and_name
from vvenv.estimation.features import FeatureSpec, vx_feature_names, vy_feature_names
from vvenv.estimation.fnn import NumpyFNN
from vvenv.estimation.rear_axle import CAR_FIELDS, STATE_FIELDS, RearAxleFilter
from vvenv.estimation.wheel_speed import STEER_LIMIT

ONNX_OPSET = 17  # onnxruntime >= 1.13, TensorRT 8.6, OpenVINO 2022.3 and later read it
ONNX_IR_VERSION = 8


def onnx_model(artifact, dtype: str = "float32", model_name: str | None = None):
    """Both networks as one ONNX graph: UNSCALED features in, velocities out.

    The graph covers exactly ``artifact.estimate_vx`` and ``artifact.estimate_vy``: the Eq. (7) scaling by the
    stored maxima, the clip to +-``spec["clip"]`` (when the model has one), the network, its mirror
    symmetrisation (f(x) + parity f(sign * x[perm])) / 2 (when it has one) and, for vx with ``spec["residual"]``,
    the wheel velocity mean(R_eff w_i) of the unscaled inputs added to the output. It does NOT cover the causal
    input filter, the history ring or the feature equations (``features.vx_features``, ``vy_features``): the
    caller computes the features, and the vy features need the vx estimate of the same sample (a_y - r vx_hat,
    vx_hat delta l_r / L), so a runtime computes vx first and then the vy features (or uses the C export, which
    does all of it).

    Inputs: ``vx_features`` (N, 15) and ``vy_features`` (N, len(spec["vy_features"])), in the order of
    ``spec["vx_features"]`` / ``spec["vy_features"]`` (stored in the graph's metadata). Outputs: ``vx_hat``,
    ``vy_hat`` (N,) [m/s]. The two halves are independent: feed zeros to the one not needed.

    Args:
        artifact: an ``EstimatorArtifact``, ``"fnn"`` or the path of an estimator ``.npz``.
        dtype: ``"float32"`` (what deployment runtimes take) or ``"float64"`` (the numpy networks' arithmetic).

    Returns:
        an ``onnx.ModelProto`` (``.SerializeToString()`` for the bytes); needs the ``onnx`` package.
    """
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError as err:
        raise ExportError("the ONNX export needs the onnx package: pip install onnx") from err
    if dtype not in ("float32", "float64"):
        raise InvalidParameterError(f"dtype must be float32 or float64, got {dtype!r}")
    artifact, name, provenance = _artifact_and_name(artifact, model_name)
    spec = FeatureSpec.from_dict(artifact.spec)
    np_type = np.float32 if dtype == "float32" else np.float64
    elem = TensorProto.FLOAT if dtype == "float32" else TensorProto.DOUBLE
    nodes, inits = [], []

    def const(tag: str, value, np_dtype=None) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=np_dtype or np_type), tag))
        return tag

    def node(op: str, inputs: list[str], output: str, **attrs) -> str:
        nodes.append(helper.make_node(op, inputs, [output], name=output, **attrs))
        return output

    def network(tag: str, net_tag: str, net: NumpyFNN, x: str) -> str:
        """The layers of ``net`` (initializers ``{net_tag}_W{i}``, ``_B{i}``) on ``x`` (N, n_in) -> (N, 1); ``tag``
        names this pass's nodes."""
        h = x
        for i in range(len(net.weights)):
            h = node("MatMul", [h, f"{net_tag}_W{i}"], f"{tag}_mm{i}")
            h = node("Add", [h, f"{net_tag}_B{i}"], f"{tag}_add{i}")
            if i < len(net.weights) - 1 and dtype == "float32":
                h = node("LeakyRelu", [h], f"{tag}_act{i}", alpha=float(net.slope))
            elif i < len(net.weights) - 1:  # LeakyRelu's alpha is a float32 attribute: max(h, slope h) in double
                scaled = node("Mul", [h, f"{net_tag}_slope"], f"{tag}_slope{i}")
                h = node("Max", [h, scaled], f"{tag}_act{i}")
        return h

    for net_tag, head in artifact.heads.items():
        net = head.net
        for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
            const(f"{net_tag}_W{i}", w.T)  # x @ W^T
            const(f"{net_tag}_B{i}", b)
        if dtype == "float64":
            const(f"{net_tag}_slope", net.slope)
        x = f"{net_tag}_features"
        xs = node("Div", [x, const(f"{net_tag}_maxima", head.maxima)], f"{net_tag}_scaled")
        if not math.isinf(head.clip):
            lo, hi = const(f"{net_tag}_clip_lo", -head.clip), const(f"{net_tag}_clip_hi", head.clip)
            xs = node("Clip", [xs, lo, hi], f"{net_tag}_clipped")
        y = network(f"{net_tag}_f", net_tag, net, xs)
        if net.mirror is not None:
            perm, sign, parity = net.mirror
            xm = node("Gather", [xs, const(f"{net_tag}_perm", perm, np.int64)], f"{net_tag}_permuted", axis=1)
            xm = node("Mul", [xm, const(f"{net_tag}_sign", sign)], f"{net_tag}_mirrored")
            ym = network(f"{net_tag}_fm", net_tag, net, xm)
            y = node("Add" if parity > 0 else "Sub", [y, ym], f"{net_tag}_sym")
            y = node("Mul", [y, const(f"{net_tag}_half", 0.5)], f"{net_tag}_half_sym")
        y = node("Reshape", [y, const(f"{net_tag}_flat", [-1], np.int64)], f"{net_tag}_net")
        if head.prior:  # the prior's columns (Head.prior_columns): their mean, R_w_* or the one vy_phys
            first, last = head.prior_columns[0], head.prior_columns[-1] + 1
            bounds = [const(f"{net_tag}_prior_{k}", [v], np.int64) for k, v in (("start", first), ("end", last))]
            columns = node("Slice", [x, *bounds, const(f"{net_tag}_prior_axis", [1], np.int64)], f"{net_tag}_prior_in")
            prior = node("ReduceMean", [columns], f"{net_tag}_prior", axes=[1], keepdims=0)
            y = node("Add", [y, prior], f"{net_tag}_residual")
        node("Identity", [y], f"{net_tag}_hat")
    names = {"vx": vx_feature_names(spec), "vy": vy_feature_names(spec)}
    graph = helper.make_graph(
        nodes,
        "vvenv_estimator",
        [helper.make_tensor_value_info(f"{t}_features", elem, ["N", len(names[t])]) for t in ("vx", "vy")],
        [helper.make_tensor_value_info(f"{t}_hat", elem, ["N"]) for t in ("vx", "vy")],
        inits,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
        producer_name="vvenv",
        producer_version=vvenv.__version__,
        doc_string=(
            "vvenv velocity estimator networks (vvenv.estimation.export.onnx_model): unscaled Eq. (3) / (4) features "
            "in (vx_features, vy_features), vx_hat, vy_hat [m/s] out; scaling, clip, mirror symmetrisation and the "
            "residual wheel velocity are inside; the causal input filter and the feature equations are not."
        ),
    )
    model.ir_version = ONNX_IR_VERSION
    meta = {
        "model": name,
        "model_provenance": provenance or "",
        "spec": json.dumps(artifact.spec, sort_keys=True),
        "training_vehicles": json.dumps(artifact.info.get("training_vehicles", [])),
        "vx_features": json.dumps(names["vx"]),
        "vy_features": json.dumps(names["vy"]),
        "units": "inputs: features as vvenv.estimation.features computes them (SI units); outputs: m/s",
    }
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    return model


def _wheel_vx(op, const, u: list[str], car) -> str:
    """``wheel_speed.wheel_vx`` in ONNX nodes, operation for operation: the median of the four wheels at the CG."""
    delta = op("Min", op("Max", op("Div", u[3], const(car.steering_ratio)), const(-STEER_LIMIT)), const(STEER_LIMIT))
    lateral = op("Mul", op("Mul", const(car.lf + car.lr), u[2]), op("Sin", delta))
    cosine = op("Cos", delta)
    half_front, half_rear = op("Mul", u[2], const(car.track_front / 2)), op("Mul", u[2], const(car.track_rear / 2))
    radius = const(car.tire_radius)
    front = [op("Div", op("Sub", op("Mul", u[i], radius), lateral), cosine) for i in (4, 5)]
    fl, fr = op("Add", front[0], half_front), op("Sub", front[1], half_front)
    rl, rr = op("Add", op("Mul", u[6], radius), half_rear), op("Sub", op("Mul", u[7], radius), half_rear)
    total = op("Add", op("Add", op("Add", fl, fr), rl), rr)
    high = op("Max", op("Max", fl, fr), op("Max", rl, rr))
    low = op("Min", op("Min", fl, fr), op("Min", rl, rr))
    return op("Div", op("Sub", op("Sub", total, high), low), const(2.0))


def rear_axle_onnx_model(vehicle, dtype: str = "float32"):
    """The rear-axle filter's step (``vvenv.estimation.rear_axle``, the default estimator) for one car as an ONNX
    graph: the same operations as ``RearAxleFilter.step`` (and ``c/rear_axle.c``), its constants inside.

    Inputs: ``state`` (17,) (``rear_axle.STATE_FIELDS``; a cold start is the metadata's ``start_state``) and
    ``inputs`` (8,): ax, ay [m/s^2], yaw rate [rad/s], steering-wheel angle [rad], omega_fl, omega_fr, omega_rl,
    omega_rr [rad/s]. Outputs: ``state_next`` (17,) and ``estimate`` (3,): vx, vy, vy_std [m/s]. The caller holds
    the state from one 100 Hz sample to the next.
    """
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError as err:
        raise ExportError("the ONNX export needs the onnx package: pip install onnx") from err
    if dtype not in ("float32", "float64"):
        raise InvalidParameterError(f"dtype must be float32 or float64, got {dtype!r}")
    np_type = np.float32 if dtype == "float32" else np.float64
    elem = TensorProto.FLOAT if dtype == "float32" else TensorProto.DOUBLE
    ref = RearAxleFilter(vehicle)
    nodes, inits, count = [], [], [0]

    def const(value, np_dtype=None) -> str:
        tag = f"c{len(inits)}"
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=np_dtype or np_type), tag))
        return tag

    def op(kind: str, *inputs: str, **attrs) -> str:
        count[0] += 1
        out = f"{kind.lower()}{count[0]}"
        nodes.append(helper.make_node(kind, list(inputs), [out], name=out, **attrs))
        return out

    car = {k: const(ref.car[k]) for k in CAR_FIELDS}
    s = {k: op("Gather", "state", const(i, np.int64), axis=0) for i, k in enumerate(STATE_FIELDS)}
    u = [op("Gather", "inputs", const(i, np.int64), axis=0) for i in range(8)]
    ay, r = u[1], u[2]
    vx = _wheel_vx(op, const, u, ref.vehicle)
    dt = car["dt"]
    alpha = op("Div", dt, op("Add", op("Mul", car["tau_per_speed"], op("Max", vx, const(0.5))), dt))
    new = dict(s)
    kin_target = op("Mul", car["lr"], r)
    new["lag_kin"] = op("Add", s["lag_kin"], op("Mul", alpha, op("Sub", kin_target, s["lag_kin"])))
    saturation = op("Add", const(1.0), op("Mul", op("Abs", op("Mul", r, vx)), car["saturation"]))
    slip_target = op("Mul", op("Mul", op("Mul", op("Mul", car["rear_mass"], vx), vx), r), saturation)
    new["lag_slip"] = op("Add", s["lag_slip"], op("Mul", alpha, op("Sub", slip_target, s["lag_slip"])))

    def highpass(k0: str, k1: str, x: str) -> str:
        y = op("Add", op("Mul", car["b0"], x), s[k0])
        new[k0] = op("Add", op("Sub", op("Mul", car["b1"], x), op("Mul", car["a1"], y)), s[k1])
        new[k1] = op("Sub", op("Mul", car["b2"], x), op("Mul", car["a2"], y))
        return y

    u_sum = op("Mul", op("Sub", ay, op("Mul", r, vx)), dt)
    z = op("Add", op("Mul", car["b0"], u_sum), s["hp0"])  # the high-pass of the running sum (_highpass_of_sum)
    new["hp0"] = op("Sub", op("Sub", s["hp1"], op("Mul", car["b0"], u_sum)), op("Mul", car["a1"], z))
    new["hp1"] = op("Neg", op("Mul", car["a2"], z))
    a = highpass("hp2", "hp3", new["lag_kin"])
    x = highpass("hp4", "hp5", new["lag_slip"])
    one = const(1.0)
    new["samples"] = op("Add", s["samples"], one)
    learn = op("And", op("Greater", car["learn"], const(0.0)), op("Greater", vx, car["v_min"]))
    learn = op("And", learn, op("Greater", new["samples"], car["start_samples"]))
    y = op("Sub", a, z)
    innovation = op("Sub", y, op("Mul", s["theta"], x))
    explained = op("Mul", s["theta"], x)
    terms = (("see", op("Mul", innovation, innovation)), ("sxx", op("Mul", x, x)), ("sxy", op("Mul", x, y)),
             ("syy", op("Mul", explained, explained)))  # fmt: skip
    for key, term in terms:
        new[key] = op("Where", learn, op("Add", s[key], term), s[key])
    new["learnt"] = op("Where", learn, op("Add", s["learnt"], one), s["learnt"])
    update = op("And", learn, op("Greater", new["learnt"], const(100.0)))
    r_var = op("Max", op("Div", new["see"], new["learnt"]), car["floor_var"])
    p = op("Div", one, op("Add", op("Div", one, car["p0"]), op("Div", new["sxx"], r_var)))
    theta = op("Mul", p, op("Add", op("Div", car["theta0"], car["p0"]), op("Div", new["sxy"], r_var)))
    new["r_var"] = op("Where", update, r_var, s["r_var"])
    new["p"] = op("Where", update, p, s["p"])
    new["theta"] = op("Where", update, theta, s["theta"])
    lo, hi = op("Div", car["theta0"], car["bound"]), op("Mul", car["theta0"], car["bound"])
    slip = op("Mul", op("Min", op("Max", new["theta"], lo), hi), new["lag_slip"])
    share = op("Mul", car["slip_std"], slip)
    var = op("Add", op("Mul", op("Mul", new["lag_slip"], new["lag_slip"]), new["p"]), new["r_var"])
    known = op("And", op("Greater", new["learnt"], const(100.0)), op("Greater", new["syy"], const(0.0)))
    unexplained = op("Where", known, op("Min", op("Div", new["see"], new["syy"]), one), one)
    var = op("Add", op("Add", var, car["floor_var"]), op("Mul", op("Mul", share, share), unexplained))
    axes = const([0], np.int64)
    column = lambda t: op("Unsqueeze", t, axes)  # noqa: E731
    nodes.append(helper.make_node("Concat", [column(new[k]) for k in STATE_FIELDS], ["state_next"], axis=0))
    estimate = [column(vx), column(op("Sub", new["lag_kin"], slip)), column(op("Sqrt", var))]
    nodes.append(helper.make_node("Concat", estimate, ["estimate"], axis=0))
    graph = helper.make_graph(
        nodes,
        "vvenv_rear_axle",
        [helper.make_tensor_value_info("state", elem, [len(STATE_FIELDS)]),
         helper.make_tensor_value_info("inputs", elem, [8])],
        [helper.make_tensor_value_info("state_next", elem, [len(STATE_FIELDS)]),
         helper.make_tensor_value_info("estimate", elem, [3])],
        inits,
    )  # fmt: skip
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
        producer_name="vvenv",
        producer_version=vvenv.__version__,
        doc_string="vvenv rear-axle filter step (vvenv.estimation.onnx_export.rear_axle_onnx_model): state and one "
        "100 Hz sample in, the next state and vx, vy, vy_std [m/s] out.",
    )
    model.ir_version = ONNX_IR_VERSION
    start = [float(ref.state[k]) for k in STATE_FIELDS]
    helper.set_model_props(
        model,
        {"vehicle": ref.vehicle.name or "", "state_fields": json.dumps(STATE_FIELDS), "start_state": json.dumps(start)},
    )
    onnx.checker.check_model(model)
    return model
