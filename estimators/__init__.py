"""Estimators behind one protocol and registry: ESKF (+ RTS smoother), the paper's ESKF, a GTSAM factor
graph (iSAM2 / fixed-lag), a filterpy EKF, multilateration, baselines; the posterior CRB; SO(3) helpers
and trajectory metrics.

Imports radio, numpy and scipy (never mujoco or gymnasium); gtsam and filterpy load when a graph or an
EKF is built.
"""

from toa5g.radio import Spec

from ._bound import PositionBound, position_bound
from ._ekf import DirectEkf
from ._eskf import ESKF_OPTIONS, G_W, DeadReckoning, Eskf, EskfConfig, EskfPaper, TruthEstimator, transition
from ._graph import GRAPH_OPTIONS, FactorGraph, GraphConfig
from ._messages import GroundTruth, ImuSample, InitialState, Message, StateEstimate
from ._metrics import (
    RelativePoseError,
    associate,
    ate,
    ate_se3,
    rmse_xyz,
    rpe,
    timing_stats,
    umeyama_se3,
)
from ._multilat import Multilateration, gauss_newton_fix
from ._quantized import QuantizedSites, cell_posterior
from ._registry import (
    Estimator,
    UnsupportedMeasurement,
    estimator_names,
    estimator_options,
    make_estimator,
    register_estimator,
)
from ._so3 import (
    quat_conj,
    quat_exp,
    quat_log,
    quat_mul,
    quat_normalize,
    quat_to_rot,
    quat_to_rot_single,
    rot_to_quat,
)
from ._stationary import RestDetector


def _eskf(initial: InitialState, config: EskfConfig | None = None, **fields: float) -> Eskf:
    return Eskf(initial, config or EskfConfig(**fields))


def _imu(initial: InitialState, config: EskfConfig | None = None, **fields: float) -> DeadReckoning:
    return DeadReckoning(initial, config or EskfConfig(**fields))


def _eskf_paper(initial: InitialState, config: EskfConfig | None = None, **fields: float) -> EskfPaper:
    return EskfPaper(initial, config or EskfConfig(**{**EskfPaper.PAPER_FIELDS, **fields}))


register_estimator("eskf", _eskf, options=ESKF_OPTIONS)
register_estimator("eskf-paper", _eskf_paper, options=ESKF_OPTIONS)
register_estimator("multilat", lambda initial: Multilateration(initial), options={})


def _graph(initial: InitialState, config: GraphConfig | None = None, **fields) -> FactorGraph:
    """``fields`` may mix GraphConfig and EskfConfig (IMU noise) fields, so one ``--option`` list serves both."""
    if config is None:
        imu_fields = {k: fields.pop(k) for k in list(fields)
                      if k in EskfConfig.__dataclass_fields__ and k not in GraphConfig.__dataclass_fields__}
        if imu_fields:
            if "imu" in fields:
                raise ValueError(f"pass the IMU noise either as imu=EskfConfig(...) or as fields {sorted(imu_fields)}, "
                                 "not both")
            fields["imu"] = EskfConfig(**imu_fields)
        config = GraphConfig(**fields)
    return FactorGraph(initial, config)


register_estimator("graph", _graph, options={**ESKF_OPTIONS, **GRAPH_OPTIONS, "imu": Spec(object)})


def _ekf(initial: InitialState, config: EskfConfig | None = None, **fields: float) -> DirectEkf:
    return DirectEkf(initial, config or EskfConfig(**fields))


register_estimator("ekf", _ekf, options=ESKF_OPTIONS)
register_estimator("imu", _imu, options=ESKF_OPTIONS)
register_estimator("truth", TruthEstimator, options={})

__all__ = [
    "ESKF_OPTIONS",
    "GRAPH_OPTIONS",
    "G_W",
    "DeadReckoning",
    "DirectEkf",
    "Eskf",
    "EskfConfig",
    "EskfPaper",
    "Estimator",
    "FactorGraph",
    "GraphConfig",
    "GroundTruth",
    "ImuSample",
    "InitialState",
    "Message",
    "Multilateration",
    "PositionBound",
    "QuantizedSites",
    "RelativePoseError",
    "RestDetector",
    "StateEstimate",
    "TruthEstimator",
    "UnsupportedMeasurement",
    "associate",
    "ate",
    "ate_se3",
    "cell_posterior",
    "estimator_names",
    "estimator_options",
    "gauss_newton_fix",
    "make_estimator",
    "position_bound",
    "quat_conj",
    "quat_exp",
    "quat_log",
    "quat_mul",
    "quat_normalize",
    "quat_to_rot",
    "quat_to_rot_single",
    "register_estimator",
    "rmse_xyz",
    "rot_to_quat",
    "rpe",
    "timing_stats",
    "transition",
    "umeyama_se3",
]
