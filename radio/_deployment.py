"""Deployments: the flight volume, the base stations, the obstacles and the radio setup of one site.

A ``Deployment`` is plain data (numpy only), loaded from TOML, YAML or JSON (``Deployment.load``), written back
(``save``) and checked on the way in: every error names the file, the key, what was expected and what came.
Built-ins by name (``get_deployment``): ``paper`` (the paper's room and its 5 BS; ``paper:K`` = the first K) and
``factory`` (an industrial hall with racks and pillars). ``NAME:K`` (or ``FILE:K``) keeps the first K BS.

Line of sight is geometry: ``Deployment.loss_db(p_WU)`` is the summed penetration loss of the obstacles that
each UE–BS segment crosses (0: line of sight; inf: an opaque obstacle). The MuJoCo scene of ``toa5g.env`` answers
the same question by ray casting, and a test holds the two equal.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ._clock import CLOCK_OPTIONS, ClockModel
from ._errors import unknown_name
from ._files import CONFIG_FORMATS, parse_config_text, write_text_atomic
from ._layout import PAPER_BS_POSITIONS, BsLayout
from ._scenario import SCENARIOS, get_scenario
from ._schema import check_options

DEPLOYMENT_SUFFIXES = tuple(CONFIG_FORMATS)
MAX_BS = 64
"""The most base stations a deployment holds."""
MAX_COORDINATE_M = 1e4
"""The largest |coordinate| a deployment accepts [m] (a site, not a map: 10 km)."""
OBSTACLE_KINDS = ("box", "cylinder")
RADIO_MODELS = ("gaussian", "quantized", "signal")

MATERIALS = {
    "glass": (2.0, 0.2),
    "irr_glass": (23.0, 0.3),
    "concrete": (5.0, 4.0),
    "wood": (4.85, 0.12),
}
"""Penetration loss a + b·f_GHz [dB] of TR 38.901 Table 7.4.3-1 (standard multi-pane glass, IRR glass, concrete,
wood), evaluated at the scenario's carrier."""


class DeploymentError(ValueError):
    """A deployment file or object that cannot be used (the message names the file, the key and the fix)."""


@dataclass(frozen=True, kw_only=True)
class Room:
    """The flight volume, an axis-aligned box in W [m] (leaving it ends an env episode)."""

    min: tuple[float, float, float]
    max: tuple[float, float, float]

    @property
    def center(self) -> np.ndarray:
        return (np.array(self.min) + np.array(self.max)) / 2.0

    @property
    def half_size(self) -> np.ndarray:
        return (np.array(self.max) - np.array(self.min)) / 2.0

    def contains(self, p: np.ndarray) -> np.ndarray:
        """(N,) bool: the points (N, 3) lie inside the box (its faces included)."""
        p = np.atleast_2d(p)
        return np.all((p >= np.array(self.min)) & (p <= np.array(self.max)), axis=1)


@dataclass(frozen=True, kw_only=True)
class BaseStation:
    """One gNB antenna: its id (a name), position in W [m] and an optional scenario of its own."""

    id: str
    position: tuple[float, float, float]
    scenario: str | None = None


@dataclass(frozen=True, kw_only=True)
class Obstacle:
    """Something in the hall that blocks radio links (and the vehicle).

    Args:
        kind: ``box`` (axis-aligned: ``center``, ``half_size``) or ``cylinder`` (vertical axis: ``center``,
            ``radius``, ``half_height``).
        penetration_loss_db: extra loss of a direct path through it [dB]; inf: opaque (the direct path is gone).
        material: where the loss comes from, if from TR 38.901 Table 7.4.3-1 (``concrete``, ``wood``, ...): it sets
            ``penetration_loss_db`` at the deployment's carrier (a loss given beside it is replaced).
        name: a label for renders and recordings.
    """

    kind: str
    center: tuple[float, float, float]
    half_size: tuple[float, float, float] | None = None
    radius: float | None = None
    half_height: float | None = None
    penetration_loss_db: float = 20.0
    material: str | None = None
    name: str = ""

    def contains(self, p: np.ndarray, strict: bool = False) -> np.ndarray:
        """(N,) bool: the points (N, 3) lie inside the obstacle (on its surface too unless ``strict``)."""
        d = np.atleast_2d(p) - np.array(self.center)
        inside = np.less if strict else np.less_equal
        if self.kind == "box":
            return np.all(inside(np.abs(d), np.array(self.half_size)), axis=1)
        return inside(d[:, 0] ** 2 + d[:, 1] ** 2, self.radius ** 2) & inside(np.abs(d[:, 2]), self.half_height)

    def crossed(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(...) bool: the segments a → b (both (..., 3)) pass through the obstacle's interior."""
        a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
        c = np.array(self.center)
        o, u = a - c, b - a  # segment o + s·u, s in [0, 1], in the obstacle's frame
        lo, hi = np.zeros(a.shape[:-1]), np.ones(a.shape[:-1])
        if self.kind == "box":
            axes = [(o[..., i], u[..., i], self.half_size[i]) for i in range(3)]
        else:
            axes = [(o[..., 2], u[..., 2], self.half_height)]
        with np.errstate(divide="ignore", invalid="ignore"):
            for oi, ui, h in axes:  # slab clipping (Kay–Kajiya)
                s1, s2 = (-h - oi) / ui, (h - oi) / ui
                parallel = ui == 0
                inside = np.abs(oi) < h
                lo = np.where(parallel, np.where(inside, lo, np.inf), np.maximum(lo, np.minimum(s1, s2)))
                hi = np.where(parallel, np.where(inside, hi, -np.inf), np.minimum(hi, np.maximum(s1, s2)))
            if self.kind == "cylinder":  # |(o + s·u)_xy| < r: a quadratic in s
                qa = u[..., 0] ** 2 + u[..., 1] ** 2
                qb = 2.0 * (o[..., 0] * u[..., 0] + o[..., 1] * u[..., 1])
                qc = o[..., 0] ** 2 + o[..., 1] ** 2 - self.radius ** 2
                disc = qb * qb - 4.0 * qa * qc
                root = np.sqrt(np.maximum(disc, 0.0))
                s1, s2 = (-qb - root) / (2.0 * qa), (-qb + root) / (2.0 * qa)
                vertical = qa == 0
                lo = np.where(vertical, np.where(qc < 0, lo, np.inf), np.where(disc > 0, np.maximum(lo, s1), np.inf))
                hi = np.where(vertical, hi, np.minimum(hi, s2))
        return hi - lo > 1e-9


@dataclass(frozen=True, kw_only=True)
class RadioSetup:
    """The radio chain a deployment runs by default (every entry point can override each field).

    Args:
        model: ``gaussian``/``quantized`` (statistical range models) or ``signal`` (PRS + channel + detector).
        detector: ToA detector of the signal chain (``paper``, ``refined``, ``tapered``, ``robust``).
        snr_db: per-RE SNR of the signal chain [dB]; None: link budget (path loss, 0 dBm, 7 dB noise figure).
        rate_hz: ToA epochs per second, all BS at each epoch [Hz].
    """

    model: str = "quantized"
    detector: str = "paper"
    snr_db: float | None = 10.0
    rate_hz: float = 5.0


@dataclass(frozen=True, kw_only=True)
class NlosModel:
    """The excess delay of an obstructed link for the statistical range models.

    TR 38.901 §7.6.9 (absolute time of arrival, InF): lg(Δτ/s) ~ N(mu, sigma), mu = −7.5, sigma = 0.4 (median
    31.6 ns, 9.5 m), decorrelated over 6 m (InF-SL/DL). Each link's normal deviate follows the UE along its path
    with correlation exp(−Δs/decorrelation_m), so a link stays biased by about the same amount while it is blocked.
    3GPP gives this model for InF only; it is used for every scenario here, for want of a published InH one.
    """

    lg_delay_mu: float = -7.5
    lg_delay_sigma: float = 0.4
    decorrelation_m: float = 6.0


@dataclass(frozen=True, kw_only=True)
class Deployment:
    """A site: the flight volume, base stations, obstacles, scenario and radio defaults (see the module docstring).

    Args:
        name: a short label (``paper:5``, ``factory``, ``lab``).
        room: the flight volume.
        bs: the base stations (ranges carry ``bs_id`` = the row here).
        obstacles: what blocks links.
        scenario: the radio scenario of every BS without one of its own (``industrial``, ``3gpp``, ``mmmagic``).
        radio: the radio chain defaults. nlos: the statistical radios' NLOS excess delay.
        clock: the UE clock and the gNBs' synchronization (used by the measurement kinds other than ``toa``).
        source: where it was read from (messages only; not part of ``content_hash``).
    """

    name: str
    room: Room
    bs: tuple[BaseStation, ...]
    obstacles: tuple[Obstacle, ...] = ()
    scenario: str = "mmmagic"
    radio: RadioSetup = field(default_factory=RadioSetup)
    nlos: NlosModel = field(default_factory=NlosModel)
    clock: ClockModel = field(default_factory=ClockModel)
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        checked = _check(self.to_dict(), self.source or self.name or "deployment")
        for key in ("room", "bs", "obstacles", "scenario", "radio", "nlos", "clock"):
            object.__setattr__(self, key, getattr(checked, key))

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "deployment") -> Deployment:
        """A deployment from the file layout (``room``, ``bs``, ``obstacle``, ``radio``, ``nlos`` tables)."""
        checked = _check(data, source)
        return cls(name=checked.name, room=checked.room, bs=checked.bs, obstacles=checked.obstacles,
                   scenario=checked.scenario, radio=checked.radio, nlos=checked.nlos, clock=checked.clock,
                   source=source)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Deployment:
        """Read a deployment file (TOML, YAML or JSON, by suffix)."""
        path = Path(path).expanduser()
        if path.suffix.lower() not in DEPLOYMENT_SUFFIXES:
            raise DeploymentError(f"{path}: expected a deployment file ending in {', '.join(DEPLOYMENT_SUFFIXES)}, "
                                  f"got {path.suffix or 'no suffix'!r}")
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise DeploymentError(f"{path}: no such deployment file; pass a TOML/YAML/JSON file or a built-in "
                                  f"name ({', '.join(BUILTIN_DEPLOYMENTS)})") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise DeploymentError(f"{path}: cannot read the deployment file ({exc})") from None
        try:
            data = parse_config_text(path, text)
        except ValueError as exc:  # the parsers' own errors say where the syntax broke
            raise DeploymentError(str(exc)) from None
        if not isinstance(data, dict):
            raise DeploymentError(f"{path}: expected a table of keys at the top, got {type(data).__name__}")
        data.setdefault("name", path.stem)
        return cls.from_dict(data, str(path))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the deployment (TOML, YAML or JSON, by suffix); ``load`` reads it back equal."""
        path = Path(path).expanduser()
        data = self.to_dict()
        suffix = path.suffix.lower()
        if suffix == ".toml":
            text = _toml(data)
        elif suffix == ".json":
            text = json.dumps(data, indent=2) + "\n"
        elif suffix in (".yaml", ".yml"):
            import yaml

            text = yaml.safe_dump(data, sort_keys=False)
        else:
            raise DeploymentError(f"{path}: expected a file name ending in {', '.join(DEPLOYMENT_SUFFIXES)}")
        return write_text_atomic(path, text)

    def to_dict(self) -> dict[str, Any]:
        """The file layout as plain JSON-ready values (opaque losses as the string ``"opaque"``)."""
        obstacles = []
        for ob in self.obstacles:
            d = {k: v for k, v in asdict(ob).items() if v is not None and v != ""}
            if ob.material is not None:  # the loss follows the carrier: written as the material only
                del d["penetration_loss_db"]
            elif math.isinf(ob.penetration_loss_db):
                d["penetration_loss_db"] = "opaque"
            obstacles.append(d)
        bs = [{k: v for k, v in asdict(b).items() if v is not None} for b in self.bs]
        data = {"name": self.name, "scenario": self.scenario, "room": asdict(self.room), "bs": bs,
                "obstacle": obstacles, "radio": asdict(self.radio), "nlos": asdict(self.nlos)}
        if self.clock != ClockModel():  # written only when set: sites without one keep their content hash
            data["clock"] = {k: v for k, v in asdict(self.clock).items() if v is not None}
        return json.loads(json.dumps(data))  # tuples become lists: the same value as after a JSON round trip

    # -- derived views --------------------------------------------------------------------------
    @property
    def layout(self) -> BsLayout:
        """The BS positions as a ``BsLayout`` (names = the ids)."""
        return BsLayout(p_WA=np.array([b.position for b in self.bs], float), names=tuple(b.id for b in self.bs))

    @property
    def p_WA(self) -> np.ndarray:
        return self.layout.p_WA

    @property
    def scenarios(self) -> tuple[str, ...]:
        """The scenario of each BS (its own, else the deployment's)."""
        return tuple(b.scenario or self.scenario for b in self.bs)

    @property
    def content_hash(self) -> str:
        """12 hex digits of what the deployment holds (its name and source excluded)."""
        data = self.to_dict()
        data.pop("name")
        return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]

    def first(self, k: int) -> Deployment:
        """The same site with only its first ``k`` base stations (named ``NAME:k``)."""
        if not 1 <= k <= len(self.bs):
            where = self.name if not self.source or self.source.startswith("built-in") else self.source
            raise DeploymentError(f"{where}: has {len(self.bs)} base stations, asked for the first {k} (--bs K takes "
                                  f"1..{len(self.bs)})")
        if k == len(self.bs) and ":" in self.name:
            return self
        base = self.name.split(":")[0]
        return replace(self, name=f"{base}:{k}", bs=self.bs[:k])

    def with_radio(self, *, scenario: str | None = None, bs: int | None = None, **radio: Any) -> Deployment:
        """This deployment with the shorthand overrides applied: ``scenario`` (every BS), the first ``bs`` BS, and
        ``RadioSetup`` fields (``model``, ``detector``, ``snr_db``, ``rate_hz``); None keeps a value (``snr_db``
        takes ``"link_budget"`` for the link budget). Each value is checked as a deployment file's would be."""
        if bs is not None and self.name.startswith("paper:") and not 2 <= bs <= 5:
            raise DeploymentError(f"the paper's layout has 2..5 BS, got n_bs={bs!r}")
        out = self if bs is None else self.first(bs)
        if scenario is not None:
            out = replace(out, scenario=scenario, bs=tuple(replace(b, scenario=None) for b in out.bs))
        changes = {k: v for k, v in radio.items() if v is not None}
        if changes.get("snr_db") == "link_budget":
            changes["snr_db"] = None
        if changes:
            try:
                out = replace(out, radio=replace(out.radio, **changes))
            except DeploymentError as exc:  # the value came from a flag or keyword, not from the file
                given = ", ".join(f"{k}={v!r}" for k, v in changes.items())
                raise DeploymentError(f"{exc} (given as an override: {given})") from None
        return out

    def loss_db(self, p_WU: np.ndarray, p_WA: np.ndarray | None = None) -> np.ndarray:
        """(N, K) summed penetration loss of the obstacles each UE (N, 3) → BS segment crosses [dB] (0: LOS)."""
        p_WU = np.atleast_2d(np.asarray(p_WU, float))
        p_WA = self.p_WA if p_WA is None else np.asarray(p_WA, float)
        loss = np.zeros((len(p_WU), len(p_WA)))
        for ob in self.obstacles:
            hit = ob.crossed(p_WU[:, None, :], p_WA[None, :, :])
            loss = np.where(hit, loss + ob.penetration_loss_db, loss)
        return loss

    def describe(self) -> str:
        """One line: name, BS count, obstacles, scenario, radio."""
        r = self.radio
        return (f"{self.name} ({len(self.bs)} BS, {len(self.obstacles)} obstacles, {self.scenario}, {r.model}, "
                f"{r.rate_hz:g} Hz, #{self.content_hash})")


# -- validation ----------------------------------------------------------------------------------
_NLOS_RANGES = {"lg_delay_mu": (-12.0, -5.0, ""), "lg_delay_sigma": (0.0, 2.0, ""),
                "decorrelation_m": (0.0, MAX_COORDINATE_M, " m")}
_TOP_KEYS = ("name", "scenario", "room", "bs", "obstacle", "obstacles", "radio", "nlos", "clock")
_BS_KEYS = ("id", "position", "scenario")
_OBSTACLE_KEYS = ("kind", "center", "half_size", "radius", "half_height", "penetration_loss_db", "material", "name")


@dataclass(frozen=True)
class _Checked:
    name: str
    room: Room
    bs: tuple[BaseStation, ...]
    obstacles: tuple[Obstacle, ...]
    scenario: str
    radio: RadioSetup
    nlos: NlosModel
    clock: ClockModel


def _fail(source: str, key: str, expected: str, got: Any) -> DeploymentError:
    return DeploymentError(f"{source}: {key}: expected {expected}, got {got!r}")


def _unknown_keys(source: str, where: str, data: Mapping[str, Any], valid: tuple[str, ...]) -> None:
    for key in data:
        if key not in valid:
            raise DeploymentError(str(unknown_name(f"key in {source}: {where}".rstrip(), str(key), valid)))


def _name(source: str, key: str, value: Any, kind: str, valid) -> str:
    """``value`` if it is one of the names ``valid``, else an error naming the file and key (with a did-you-mean)."""
    if not isinstance(value, str) or value not in valid:
        raise DeploymentError(str(unknown_name(f"{kind} in {source}: {key}:", str(value), valid)))
    return value


def _table(source: str, key: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _fail(source, key, "a table of keys", value)
    return value


def _number(source: str, key: str, value: Any, low: float = -math.inf, low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _fail(source, key, "a finite number", value)
    if value < low or (low_open and value == low):
        raise _fail(source, key, f"a number {'>' if low_open else '>='} {low:g}", value)
    return float(value)


def _vec3(source: str, key: str, value: Any, positive: bool = False) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3 or any(
            isinstance(v, bool) or not isinstance(v, int | float) or not abs(v) <= MAX_COORDINATE_M for v in value):
        raise _fail(source, key, f"3 finite numbers within ±{MAX_COORDINATE_M:g} [m]", value)
    if positive and min(value) <= 0:
        raise _fail(source, key, "3 numbers > 0 [m]", value)
    return (float(value[0]), float(value[1]), float(value[2]))


def _scenario(source: str, key: str, value: Any) -> str:
    if not isinstance(value, str):
        raise _fail(source, key, f"a scenario name ({', '.join(SCENARIOS)})", value)
    try:
        return get_scenario(value).name
    except KeyError as exc:
        raise DeploymentError(f"{source}: {key}: {exc}") from None


def _check(data: Mapping[str, Any], source: str) -> _Checked:
    """Validate the file layout; raise ``DeploymentError`` naming the key on the first problem."""
    from ._receiver import DETECTORS

    _unknown_keys(source, "", data, _TOP_KEYS)
    name = data.get("name", "deployment")
    if not isinstance(name, str) or not name:
        raise _fail(source, "name", "a non-empty string", name)
    scenario = _scenario(source, "scenario", data.get("scenario", "mmmagic"))
    if "room" not in data:
        raise DeploymentError(f"{source}: missing key 'room' (a table with min = [x, y, z] and max = [x, y, z] [m])")
    room_d = _table(source, "room", data["room"])
    _unknown_keys(source, "room.", room_d, ("min", "max"))
    for key in ("min", "max"):
        if key not in room_d:
            raise DeploymentError(f"{source}: room: missing key {key!r} (3 numbers [m])")
    lo, hi = _vec3(source, "room.min", room_d["min"]), _vec3(source, "room.max", room_d["max"])
    if not all(a < b for a, b in zip(lo, hi, strict=True)):
        raise _fail(source, "room", "min < max on every axis", {"min": list(lo), "max": list(hi)})
    room = Room(min=lo, max=hi)

    obstacles_raw = data.get("obstacle", data.get("obstacles", []))
    if "obstacle" in data and "obstacles" in data:
        raise DeploymentError(f"{source}: both 'obstacle' and 'obstacles'; use one ([[obstacle]] tables)")
    if not isinstance(obstacles_raw, list):
        raise _fail(source, "obstacle", "a list of obstacle tables ([[obstacle]])", obstacles_raw)
    obstacles = []
    for i, raw in enumerate(obstacles_raw):
        where = f"obstacle[{i}]"
        ob = _table(source, where, raw)
        _unknown_keys(source, f"{where}.", ob, _OBSTACLE_KEYS)
        kind = _name(source, f"{where}.kind", ob.get("kind"), "obstacle kind", OBSTACLE_KINDS)
        if "center" not in ob:
            raise DeploymentError(f"{source}: {where}: missing key 'center' (3 numbers [m])")
        center = _vec3(source, f"{where}.center", ob["center"])
        shape: dict[str, Any] = {}
        if kind == "box":
            if "half_size" not in ob:
                raise DeploymentError(f"{source}: {where}: a box needs 'half_size' (3 numbers > 0 [m])")
            extra = [k for k in ("radius", "half_height") if k in ob]
            if extra:
                raise DeploymentError(f"{source}: {where}: a box takes half_size, not {extra[0]!r}")
            shape["half_size"] = _vec3(source, f"{where}.half_size", ob["half_size"], positive=True)
        else:
            for key in ("radius", "half_height"):
                if key not in ob:
                    raise DeploymentError(f"{source}: {where}: a cylinder needs 'radius' and 'half_height' [m]")
                shape[key] = _number(source, f"{where}.{key}", ob[key], 0.0, low_open=True)
            if "half_size" in ob:
                raise DeploymentError(f"{source}: {where}: a cylinder takes radius and half_height, not half_size")
        material = ob.get("material")
        loss = ob.get("penetration_loss_db")
        if material is not None:
            _name(source, f"{where}.material", material, "material", MATERIALS)
            if loss is not None:
                raise DeploymentError(f"{source}: {where}: give penetration_loss_db or material, not both")
            a, b = MATERIALS[material]
            loss = a + b * get_scenario(scenario).carrier_hz / 1e9
        elif loss is None:
            loss = Obstacle.penetration_loss_db
        if loss == "opaque":
            loss = math.inf
        elif not (isinstance(loss, int | float) and not isinstance(loss, bool) and (math.isinf(loss) or
                                                                                      math.isfinite(loss))):
            raise _fail(source, f"{where}.penetration_loss_db", "a number >= 0 [dB] or \"opaque\"", loss)
        if not loss >= 0:
            raise _fail(source, f"{where}.penetration_loss_db", "a number >= 0 [dB] or \"opaque\"", loss)
        label = ob.get("name", "")
        if not isinstance(label, str):
            raise _fail(source, f"{where}.name", "a string", label)
        obstacles.append(Obstacle(kind=kind, center=center, penetration_loss_db=float(loss), material=material,
                                  name=label, **shape))

    bs_raw = data.get("bs")
    if bs_raw is None:
        raise DeploymentError(f"{source}: missing key 'bs' (a list of [[bs]] tables with id and position)")
    if not isinstance(bs_raw, list) or not 1 <= len(bs_raw) <= MAX_BS:
        raise _fail(source, "bs", f"a list of 1 to {MAX_BS} base-station tables ([[bs]])", bs_raw)
    stations, ids = [], set()
    for i, raw in enumerate(bs_raw):
        where = f"bs[{i}]"
        b = _table(source, where, raw)
        _unknown_keys(source, f"{where}.", b, _BS_KEYS)
        if "position" not in b:
            raise DeploymentError(f"{source}: {where}: missing key 'position' (3 numbers [m])")
        position = _vec3(source, f"{where}.position", b["position"])
        bs_id = b.get("id", f"BS{i + 1}")
        if not isinstance(bs_id, str | int) or isinstance(bs_id, bool) or str(bs_id) == "":
            raise _fail(source, f"{where}.id", "a non-empty name", bs_id)
        bs_id = str(bs_id)
        if bs_id in ids:
            raise DeploymentError(f"{source}: {where}.id: {bs_id!r} is used twice; base-station ids must be unique")
        ids.add(bs_id)
        own = None if b.get("scenario") is None else _scenario(source, f"{where}.scenario", b["scenario"])
        for j, ob in enumerate(obstacles):
            if ob.contains(np.array(position), strict=True)[0]:  # on its face (mounted there) is fine
                raise DeploymentError(f"{source}: {where} ({bs_id!r}) at {list(position)} is inside obstacle[{j}] "
                                      f"({ob.kind} at {list(ob.center)}); move the BS or the obstacle")
        stations.append(BaseStation(id=bs_id, position=position, scenario=own))

    radio_d = _table(source, "radio", data.get("radio", {}))
    _unknown_keys(source, "radio.", radio_d, ("model", "detector", "snr_db", "rate_hz"))
    model = _name(source, "radio.model", radio_d.get("model", RadioSetup.model), "radio model", RADIO_MODELS)
    detector = _name(source, "radio.detector", radio_d.get("detector", RadioSetup.detector), "detector", DETECTORS)
    snr = radio_d.get("snr_db", RadioSetup.snr_db)
    snr = None if snr is None or snr == "link_budget" else _number(source, "radio.snr_db", snr)
    rate = _number(source, "radio.rate_hz", radio_d.get("rate_hz", RadioSetup.rate_hz))
    if not 0.01 <= rate <= 1000:
        raise _fail(source, "radio.rate_hz", "a rate in [0.01, 1000] Hz", rate)
    radio = RadioSetup(model=model, detector=detector, snr_db=snr, rate_hz=rate)

    nlos_d = _table(source, "nlos", data.get("nlos", {}))
    _unknown_keys(source, "nlos.", nlos_d, ("lg_delay_mu", "lg_delay_sigma", "decorrelation_m"))
    values = {}
    for key, (lo, hi, unit) in _NLOS_RANGES.items():  # physical ranges: 1 ps to 10 µs excess, up to 2 decades spread
        value = _number(source, f"nlos.{key}", nlos_d.get(key, getattr(NlosModel, key)))
        if not lo <= value <= hi:
            raise _fail(source, f"nlos.{key}", f"a number in [{lo:g}, {hi:g}]{unit}", value)
        values[key] = value
    if values["decorrelation_m"] == 0:
        raise _fail(source, "nlos.decorrelation_m", "a distance > 0 [m]", 0)
    nlos = NlosModel(**values)

    clock_d = dict(_table(source, "clock", data.get("clock", {})))
    _unknown_keys(source, "clock.", clock_d, tuple(CLOCK_OPTIONS))
    reference = clock_d.get("tdoa_reference")
    if reference is not None:  # a BS id, which a file may write as a number
        if str(reference) not in ids:
            raise _fail(source, "clock.tdoa_reference", f"one of the BS ids ({', '.join(sorted(ids))})", reference)
        clock_d["tdoa_reference"] = str(reference)
    try:
        clock = ClockModel(**check_options(f"{source}: clock", clock_d, CLOCK_OPTIONS))
    except ValueError as exc:  # the options' own errors name the key, what was expected and what came
        raise DeploymentError(str(exc)) from None
    return _Checked(name, room, tuple(stations), tuple(obstacles), scenario, radio, nlos, clock)


def _toml(data: Mapping[str, Any]) -> str:
    """The deployment layout as TOML (scalars, arrays of numbers, tables, arrays of tables: all it needs)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    lines = [f"{k} = {value(data[k])}" for k in ("name", "scenario")]
    for table in ("room", "radio", "nlos", "clock"):
        if table not in data:
            continue
        lines += ["", f"[{table}]"] + [f"{k} = {value(v)}" for k, v in data[table].items() if v is not None]
        if table == "radio" and data["radio"]["snr_db"] is None:
            lines.append('snr_db = "link_budget"')
    for key, items in (("bs", data["bs"]), ("obstacle", data["obstacle"])):
        for item in items:
            lines += ["", f"[[{key}]]"] + [f"{k} = {value(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


# -- built-ins -----------------------------------------------------------------------------------
def _paper() -> Deployment:
    return Deployment(name="paper:5", room=Room(min=(-4.0, -4.0, 0.0), max=(4.0, 4.0, 3.5)),
                      bs=tuple(BaseStation(id=f"BS{k + 1}", position=tuple(p)) for k, p in
                               enumerate(PAPER_BS_POSITIONS.tolist())), source="built-in paper")


def _factory() -> Deployment:
    # A 20 m × 12 m × 6 m production hall (a small hall by TR 38.901 Table 7.2-4 standards, whose calibration halls
    # are 120 m × 60 m × 10 m): two 14 m rows of 5 m high shelving along x with a 5 m central aisle, and concrete
    # pillars at the rack ends. Loaded steel racks are taken as 30 dB (more than concrete's 25 dB at 5 GHz in
    # 38.901 Table 7.4.3-1; there is no published value for goods on shelving); pillars are concrete. Ten gNBs:
    # three on each long wall at 3 m (behind the racks as seen from the aisle: the NLOS links), one on each end
    # wall at 4 m and two on the ceiling, the InF-DL "BS below the clutter" case plus a few clear lines.
    racks = [{"kind": "box", "center": [0.0, y, 2.5], "half_size": [7.0, 0.6, 2.5], "penetration_loss_db": 30.0,
              "name": f"rack {side}"} for y, side in ((3.2, "north"), (-3.2, "south"))]
    pillars = [{"kind": "cylinder", "center": [x, y, 3.0], "radius": 0.3, "half_height": 3.0, "material": "concrete",
                "name": f"pillar {x:+g} {y:+g}"} for x in (-8.5, 8.5) for y in (-3.2, 3.2)]
    walls = [("N1", (-6.0, 5.9, 3.0)), ("N2", (0.0, 5.9, 3.0)), ("N3", (6.0, 5.9, 3.0)),
             ("S1", (-6.0, -5.9, 3.0)), ("S2", (0.0, -5.9, 3.0)), ("S3", (6.0, -5.9, 3.0)),
             ("W", (-9.9, 0.0, 4.0)), ("E", (9.9, 0.0, 4.0)), ("C1", (-4.0, 0.0, 5.8)), ("C2", (4.0, 0.0, 5.8))]
    data = {"name": "factory", "scenario": "industrial", "room": {"min": [-10.0, -6.0, 0.0], "max": [10.0, 6.0, 6.0]},
            "bs": [{"id": i, "position": list(p)} for i, p in walls], "obstacle": racks + pillars}
    return Deployment.from_dict(data, "built-in factory")


BUILTIN_DEPLOYMENTS = {"paper": _paper, "factory": _factory}
"""Built-in deployments by name (``NAME:K``: the first K base stations)."""


def get_deployment(spec: str | os.PathLike | Deployment) -> Deployment:
    """A deployment from a built-in name (``paper``, ``paper:3``, ``factory``, ``factory:6``), a file, or itself."""
    if isinstance(spec, Deployment):
        return spec
    text = os.fspath(spec)
    head, colon, tail = text.rpartition(":")
    if colon and tail.isdigit() and Path(head).suffix.lower() in DEPLOYMENT_SUFFIXES:  # lab.toml:3
        return Deployment.load(head).first(int(tail))
    if Path(text).suffix.lower() in DEPLOYMENT_SUFFIXES or os.sep in text:
        return Deployment.load(text)
    name, sep, count = text.partition(":")
    if name not in BUILTIN_DEPLOYMENTS:
        if Path(text).exists():
            return Deployment.load(text)
        raise unknown_name("deployment (a built-in name or a .toml/.yaml/.json file)", name, BUILTIN_DEPLOYMENTS)
    deployment = BUILTIN_DEPLOYMENTS[name]()
    if not sep:
        return deployment if name != "paper" else deployment.first(len(deployment.bs))
    if not count.isdigit():
        raise DeploymentError(f"deployment {text!r}: expected NAME:K with K a number of base stations")
    return deployment.with_radio(bs=int(count))
