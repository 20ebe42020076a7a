"""Traffic settings for the six recorded NGSIM periods, named as NGSIM names them.

A :class:`PeriodSettings` is everything about a run that is not geometry: demand per lane and ramp,
vehicle mix, the distribution of driver types for car following (IDM) and lane changing (LC2013),
and the downstream bottleneck that makes the queue that spills back into the section.

``FIRST_SETTINGS`` are starting points from the NGSIM data (each period's flow in its real
macroscopic fields, the per-driver IDM fit of the real I-80 car-following pairs, the vehicle mix of
the I-80 sample); ``PERIODS``, the presets, are those with each period's
fitted parameters applied (:func:`with_params`), read from the plain file :data:`PRESETS_FILE`
(``presets.json`` beside this file). The parameters are fitted to the real macroscopic fields by
``calibrate`` (:mod:`gen.calibration`), whose ``calibrate install FILE`` alone writes that file.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class DriverDistribution:
    """Log-normal distribution of per-driver IDM and lane-change parameters.

    Medians and log-spreads of the IDM terms start from the per-follower IDM fit on the real I-80
    car-following pairs (median T 1.09 s, IQR 0.69-1.49; s0 1.70 m; a 2.79 m/s2; b 3.27 m/s2);
    each field is clipped to a range SUMO runs stably with.
    """

    n_types: int = 24
    """Number of distinct driver types drawn per run (each a SUMO vType)."""
    tau_s: tuple[float, float, float, float] = (1.09, 0.57, 0.6, 2.2)
    """Desired time headway T: (median s, log-sd, min, max)."""
    min_gap_m: tuple[float, float, float, float] = (1.70, 0.6, 0.8, 4.0)
    """Jam distance s0: (median m, log-sd, min, max)."""
    accel_mps2: tuple[float, float, float, float] = (2.79, 0.4, 1.0, 4.0)
    """Maximum acceleration a: (median m/s2, log-sd, min, max)."""
    decel_mps2: tuple[float, float, float, float] = (3.27, 0.4, 2.0, 6.0)
    """Comfortable deceleration b: (median m/s2, log-sd, min, max)."""
    speed_factor: tuple[float, float] = (1.0, 0.1)
    """Desired speed as a factor of the limit: (mean, sd) of SUMO's ``normc`` distribution."""
    lc_speed_gain: tuple[float, float] = (1.0, 0.5)
    """LC2013 ``lcSpeedGain`` eagerness: (median, log-sd)."""
    lc_cooperative: tuple[float, float] = (0.5, 1.0)
    """LC2013 ``lcCooperative``: (min, max) of a uniform draw."""
    lc_keep_right: float | None = None
    """LC2013 ``lcKeepRight`` of every auto (eagerness to keep right); None leaves SUMO's default (1.0)."""
    lc_strategic: float | None = None
    """LC2013 ``lcStrategic`` of every auto (eagerness for strategic changes: higher plans a lane's
    end from further away); None leaves SUMO's default (1.0)."""
    idm_delta: float = 4.0
    """IDM acceleration exponent delta of every auto (SUMO's ``delta``, default 4). The
    equilibrium spacing is L + (s0 + vT) / sqrt(1 - (v/v0)^delta): with delta 4 and v0 near the
    limit it is a straight line of slope T; a lower delta bends it upward with speed."""
    action_step_s: float | None = None
    """SUMO's ``actionStepLength`` of every auto: the interval between a driver's decisions
    (acceleration and lane changes), its reaction time, s; a multiple of the 0.1 s step, at most
    the shortest ``tau`` (0.6 s). None leaves SUMO's default, a decision every step."""
    awareness: float | None = None
    """SUMO's driver-state device on every auto, at this ``initialAwareness`` (0.1-1): the driver
    perceives the gap and the speed difference to the leader with an error that follows an
    Ornstein-Uhlenbeck process whose noise grows as awareness falls; None leaves the device off
    (perfect perception)."""
    error_time_scale: float | None = None
    """Driver state's ``errorTimeScaleCoefficient``: the OU error's time scale, s, is this times the
    awareness (SUMO's default 100); None leaves SUMO's default. Read only with ``awareness``."""
    error_noise: float | None = None
    """Driver state's ``errorNoiseIntensityCoefficient``: the OU error's noise intensity is this
    times (1 - awareness) (SUMO's default 0.2); None leaves SUMO's default. Read only with ``awareness``."""
    lc_assertive: float | None = None
    """LC2013 ``lcAssertive`` of every auto (willingness to accept smaller gaps on changing lanes,
    SUMO's default 1); None leaves SUMO's default."""
    lc_impatience: float | None = None
    """LC2013 ``lcImpatience`` of every auto (how waiting lowers the gap a driver accepts, SUMO's
    default 0); None leaves SUMO's default."""
    lc_sigma: float | None = None
    """``lcSigma`` of every auto: lateral positioning imperfection, a random drift of the lateral
    position about the lane centre with a spread of this many metres over a time scale of
    (1 - sigma) x 100 s, scaled by speed over the limit (SUMO's default 0; below 1: at 1 the time
    scale collapses to a step and the vehicle jumps); None leaves SUMO's default."""
    lc_speed_gain_right: float | None = None
    """LC2013 ``lcSpeedGainRight`` of every auto: how eagerly a driver changes to the right for
    speed compared with to the left (SUMO's default 0.1, a keep-left-to-pass rule; 1 treats both
    sides alike, as US freeway drivers do); None leaves SUMO's default."""
    lc_overtake_right: float | None = None
    """LC2013 ``lcOvertakeRight`` of every auto: the probability, drawn at each decision, that a
    driver passes on the right where the rule forbids it (SUMO's default 0); None leaves SUMO's default."""
    lane_change_duration_s: float | None = None
    """How long a lane change takes, s (SUMO's ``--lanechange.duration``, the whole run; the
    lateral position moves continuously across it); None: 3 s
    (:data:`sumo_scenarios.build.LANE_CHANGE_DURATION_S`). Not read with ``lateral_resolution_m``."""
    lateral_resolution_m: float | None = None
    """SUMO's sublane model for the whole run: lanes divided into sublanes of this width, m
    (``--lateral-resolution``), vehicles placed and moved laterally in continuous steps (the
    lane-change model becomes SL2015, which reads the same LC2013 eagerness terms, and
    ``lc_sigma`` then wanders within the lane); None: no sublanes."""
    stratified: bool = False
    """Draw the autos' length, s0, T, a and b at the midpoints of ``n_types`` equal-probability
    strata of each distribution (each parameter's values paired with the others' by a permutation
    drawn with the seed) instead of independently at random. With 24 random types the drawn mean
    T moves by ~0.1 s from seed to seed (median 1.13 s, log-spread 0.55: 1.11-1.36 s over seeds 0-5), and the
    section's speed with it; stratified, every seed holds the same values of each parameter."""


@dataclass(frozen=True)
class PeriodSettings:
    """The traffic of one period at one site."""

    location: str
    """Site name (``i80`` or ``us101``)."""
    period: str
    """NGSIM period name (``0400-0415``, ...) or ``congestion-<level>`` for the congestion knob."""
    label: str
    """Human-readable time of day."""
    congestion: float
    """Congestion level in [0, 1]: 0 free flow, 1 jammed. Recorded periods carry the level the
    interpolation gives them."""
    main_vph: float
    """Mainline demand entering upstream, vehicles per hour, all lanes together."""
    lane_share: tuple[float, ...]
    """Share of the mainline demand per through lane, NGSIM lane order (1 first)."""
    onramp_vph: float
    """Demand on the on-ramp, vehicles per hour."""
    offramp_share: float = 0.0
    """Share of mainline vehicles in the right lanes that take the off-ramp (US-101)."""
    truck_share: float = 0.02
    """Share of trucks (NGSIM class 3)."""
    moto_share: float = 0.007
    """Share of motorcycles (NGSIM class 1)."""
    bottleneck_lanes: int = 6
    """Lanes open in the downstream bottleneck segment (fewer than the mainline = a lane drop)."""
    bottleneck_speed_mps: float = 29.06
    """Speed limit in the bottleneck segment, m/s."""
    hov_share: float = 0.0
    """Share of autos that are high-occupancy vehicles (SUMO vClass ``hov``). Above zero, the
    site's HOV lane (:attr:`sumo_scenarios.sites.SiteSpec.hov_lane`) admits only them from the
    end of the loading stretch on; zero leaves every lane open to all (the network is unchanged)."""
    warmup_s: float = 300.0
    """Simulated time before recording starts, seconds."""
    drivers: DriverDistribution = dataclasses.field(default_factory=DriverDistribution)
    """Driver-type distribution."""

    def to_dict(self) -> dict:
        """The settings as plain values; the drivers' ``idm_delta``, ``stratified`` and
        ``action_step_s`` only where they are not the defaults (4, False, None), so a run's key (:meth:`gen.simulate.RunSpec.key`) names only the drivers
        it departs from the default with."""
        d = dataclasses.asdict(self)
        if d["drivers"]["idm_delta"] == DriverDistribution.idm_delta:
            del d["drivers"]["idm_delta"]
        if not d["drivers"]["stratified"]:
            del d["drivers"]["stratified"]
        for k in OPTIONAL_DRIVER_FIELDS:
            if d["drivers"][k] is None:
                del d["drivers"][k]
        return d


OPTIONAL_DRIVER_FIELDS = ("action_step_s", "awareness", "error_time_scale", "error_noise", "lc_assertive",
                          "lc_impatience", "lc_sigma", "lc_speed_gain_right", "lc_overtake_right", "lane_change_duration_s",
                          "lateral_resolution_m")
"""Driver fields that are None unless set (SUMO's default then); a run's key names them only where set."""


_I80_SHARE = (0.19, 0.17, 0.16, 0.16, 0.16, 0.16)
_US101_SHARE = (0.21, 0.21, 0.2, 0.19, 0.19)

FIRST_SETTINGS: dict[tuple[str, str], PeriodSettings] = {
    ("i80", "0400-0415"): PeriodSettings(
        "i80", "0400-0415", "4:00-4:15 pm", 0.45, 7100.0, _I80_SHARE, 800.0,
        bottleneck_lanes=4, bottleneck_speed_mps=14.0,
    ),
    ("i80", "0500-0515"): PeriodSettings(
        "i80", "0500-0515", "5:00-5:15 pm", 0.7, 7200.0, _I80_SHARE, 850.0,
        bottleneck_lanes=4, bottleneck_speed_mps=10.0,
    ),
    ("i80", "0515-0530"): PeriodSettings(
        "i80", "0515-0530", "5:15-5:30 pm", 0.8, 7200.0, _I80_SHARE, 850.0,
        bottleneck_lanes=4, bottleneck_speed_mps=8.0,
    ),
    ("us101", "0750-0805"): PeriodSettings(
        "us101", "0750-0805", "7:50-8:05 am", 0.3, 7800.0, _US101_SHARE, 900.0,
        offramp_share=0.1, bottleneck_lanes=4, bottleneck_speed_mps=22.0,
    ),
    ("us101", "0805-0820"): PeriodSettings(
        "us101", "0805-0820", "8:05-8:20 am", 0.5, 7800.0, _US101_SHARE, 900.0,
        offramp_share=0.1, bottleneck_lanes=4, bottleneck_speed_mps=15.0,
    ),
    ("us101", "0820-0835"): PeriodSettings(
        "us101", "0820-0835", "8:20-8:35 am", 0.6, 7800.0, _US101_SHARE, 900.0,
        offramp_share=0.1, bottleneck_lanes=4, bottleneck_speed_mps=12.0,
    ),
}

PRESETS_FILE = Path(__file__).with_name("presets.json")
"""The presets: ``{"LOCATION:PERIOD": {parameter: value}}``, each recorded period's fitted
parameters (:data:`FITTED_PARAMS`), applied on top of :data:`FIRST_SETTINGS` by :func:`with_params`."""


FITTED_PARAMS = ("main_vph", "onramp_vph", "offramp_share", "bottleneck_lanes", "bottleneck_speed_mps", "tau_s", "tau_sd",
                 "min_gap_m", "hov_share", "lc_speed_gain", "lc_keep_right", "lc_strategic", "idm_delta",
                 "stratified", "action_step_s", "warmup_s", "awareness", "error_time_scale", "error_noise",
                 "lc_assertive", "lc_impatience", "lc_sigma", "lc_cooperative", "speed_dev", "lc_speed_gain_right",
                 "lc_overtake_right", "lane_change_duration_s", "lateral_resolution_m")
"""Every parameter :func:`with_params` reads (what a calibration trial may set)."""


ACTION_GRID_S = 0.1
"""The step an action step is a multiple of (:data:`sumo_scenarios.build.STEP_LENGTH_S`)."""


def action_step(value) -> float | None:
    """An action step in seconds as SUMO takes it: None for a decision every step (0 or one
    step); ``ValueError`` outside 0-0.6 s or off the 0.1 s grid (a value that would run as
    another is refused, so a record says what ran)."""
    v = float(value)
    if not 0.0 <= v <= 0.6:
        raise ValueError(f"action_step_s: 0 to 0.6 s (at most the shortest tau), got {value!r}")
    steps = round(v / ACTION_GRID_S)
    if abs(steps * ACTION_GRID_S - v) > 1e-6:
        raise ValueError(f"action_step_s: a multiple of the {ACTION_GRID_S:g} s step, got {value!r}")
    return None if steps <= 1 else round(steps * ACTION_GRID_S, 1)


MAX_WARMUP_S = 3600.0
"""The longest warm-up a preset may carry, s."""


def warmup(value) -> float:
    """A warm-up in seconds; ``ValueError`` outside 0-:data:`MAX_WARMUP_S`."""
    v = float(value)
    if not 0.0 <= v <= MAX_WARMUP_S:
        raise ValueError(f"warmup_s is 0 to {MAX_WARMUP_S:g} s, got {value!r}")
    return v


BEHAVIOUR_BOUNDS = {"awareness": (0.1, 1.0), "error_time_scale": (0.1, 1000.0), "error_noise": (0.0, 10.0),
                    "lc_assertive": (0.01, 20.0), "lc_impatience": (-1.0, 1.0), "lc_sigma": (0.0, 0.9),
                    "lc_speed_gain_right": (0.0, 10.0), "lc_overtake_right": (0.0, 1.0), "lane_change_duration_s": (1.0, 10.0),
                    "lateral_resolution_m": (0.1, 3.6)}
"""The behaviour parameters (:data:`OPTIONAL_DRIVER_FIELDS` but the action step) and the range each
is accepted in: SUMO's own bounds where it has them (awareness at least its ``minAwareness`` 0.1,
impatience in [-1, 1]), else a range outside which a value is a typing error."""


def bounded(name: str, value, lo: float, hi: float) -> float:
    """``value`` as a float in [lo, hi]; ``ValueError`` naming ``name`` otherwise (NaN included)."""
    v = float(value)
    if not lo <= v <= hi:
        raise ValueError(f"{name}: {lo:g} to {hi:g}, got {value!r}")
    return v


def behaviour_params(params: dict) -> dict[str, float]:
    """The behaviour parameters among ``params``, each checked against :data:`BEHAVIOUR_BOUNDS`."""
    return {k: bounded(k, params[k], *b) for k, b in BEHAVIOUR_BOUNDS.items() if k in params}


def with_params(base: PeriodSettings, params: dict) -> PeriodSettings:
    """``base`` with calibrated parameters replaced: demand, on-ramp demand, off-ramp share, bottleneck lanes and
    speed, median time headway (``tau_s``), the log-spread of the time headway (``tau_sd``), the
    median jam distance (``min_gap_m``), the HOV share (``hov_share``) and the lane-change
    eagerness (``lc_speed_gain`` median, ``lc_keep_right``, ``lc_strategic``), the IDM
    acceleration exponent (``idm_delta``), the stratified driver draw (``stratified``, 0 or 1)
    and the autos' action step (``action_step_s``, s; 0 or absent: a decision every step), and
    the warm-up before recording (``warmup_s``: a fit scored after a longer warm-up generates
    with it), and the drivers' behaviour: the driver-state device (``awareness``,
    ``error_time_scale``, ``error_noise``), the lane-change model's ``lc_assertive``,
    ``lc_impatience``, ``lc_sigma`` and ``lc_cooperative`` (every auto the same), and the spread of
    the desired speed factor (``speed_dev``). Absent keys keep ``base``'s."""
    d = base.drivers
    tau = d.tau_s
    tau = (float(params.get("tau_s", tau[0])), float(params.get("tau_sd", tau[1]))) + tuple(tau[2:])
    gap = d.min_gap_m
    gap = (float(params.get("min_gap_m", gap[0])),) + tuple(gap[1:])
    gain = (float(params.get("lc_speed_gain", d.lc_speed_gain[0])), d.lc_speed_gain[1])
    lc = {k: float(params[k]) for k in ("lc_keep_right", "lc_strategic", "idm_delta") if k in params}
    if "stratified" in params:
        if float(params["stratified"]) not in (0.0, 1.0):
            raise ValueError(f"stratified: 0 or 1, got {params['stratified']!r}")
        lc["stratified"] = bool(params["stratified"])
    if "action_step_s" in params:
        lc["action_step_s"] = action_step(params["action_step_s"])
    lc.update(behaviour_params(params))
    if "lc_cooperative" in params:
        c = bounded("lc_cooperative", params["lc_cooperative"], 0.0, 1.0)
        lc["lc_cooperative"] = (c, c)
    if "speed_dev" in params:
        lc["speed_factor"] = (d.speed_factor[0], bounded("speed_dev", params["speed_dev"], 0.0, 0.5))
    drivers = dataclasses.replace(d, tau_s=tau, min_gap_m=gap, lc_speed_gain=gain, **lc)
    return dataclasses.replace(
        base, main_vph=float(params.get("main_vph", base.main_vph)),
        onramp_vph=float(params.get("onramp_vph", base.onramp_vph)),
        offramp_share=float(params.get("offramp_share", base.offramp_share)),
        bottleneck_lanes=int(params.get("bottleneck_lanes", base.bottleneck_lanes)),
        bottleneck_speed_mps=float(params.get("bottleneck_speed_mps", base.bottleneck_speed_mps)),
        hov_share=float(params.get("hov_share", base.hov_share)), drivers=drivers,
        warmup_s=warmup(params.get("warmup_s", base.warmup_s)))


def read_presets(path: Path = PRESETS_FILE) -> dict[tuple[str, str], dict]:
    """The fitted parameters of each period in a presets file (none where there is no file)."""
    if not path.exists():
        return {}
    out = {}
    for key, params in json.loads(path.read_text()).items():
        loc, _, per = key.partition(":")
        if (loc, per) not in FIRST_SETTINGS:
            raise ValueError(f"{path}: {key!r} is not a recorded period LOCATION:PERIOD")
        if bad := sorted(set(params) - set(FITTED_PARAMS)):
            raise ValueError(f"{path}: {key!r} sets unknown parameter(s) {bad}")
        out[(loc, per)] = params
    return out


def apply_presets(presets: dict[tuple[str, str], dict]) -> dict[tuple[str, str], PeriodSettings]:
    """Every recorded period's settings: :data:`FIRST_SETTINGS` with ``presets``' parameters applied."""
    return {key: with_params(s, presets[key]) if key in presets else s for key, s in FIRST_SETTINGS.items()}


PERIODS: dict[tuple[str, str], PeriodSettings] = apply_presets(read_presets())

ALIASES: dict[str, dict[str, str]] = {
    "uncongested": {"i80": "0400-0415", "us101": "0750-0805"},
    "congested": {"i80": "0500-0515", "us101": "0820-0835"},
}


def period_names(location: str) -> list[str]:
    return sorted(p for (loc, p) in PERIODS if loc == location)


def resolve_period(location: str, name: str, calibrated: bool = True) -> PeriodSettings:
    """Settings for ``name`` (an NGSIM period or an alias) at ``location``; clear error otherwise.
    ``calibrated=False`` gives the first settings the calibration starts from."""
    if name in ALIASES and location in ALIASES[name]:
        name = ALIASES[name][location]
    try:
        return (PERIODS if calibrated else FIRST_SETTINGS)[(location, name)]
    except KeyError:
        known = period_names(location) + sorted(ALIASES)
        raise ValueError(
            f"unknown period {name!r} for location {location!r}; choose one of {known}"
        ) from None


def congestion_settings(location: str, level: float) -> PeriodSettings:
    """Settings at congestion ``level`` in [0, 1] on ``location``.

    Level 0 is free flow: the bottleneck is removed (all lanes open at the limit) and demand is
    55 % of the calibrated periods'. Between 0 and 1 the demand, bottleneck speed and bottleneck
    lane count, the HOV share, the off-ramp share, the drivers' median time headway, its spread and
    median jam distance, their lane-change eagerness (speed gain, keep right, strategic) and
    behaviour (:data:`BEHAVIOUR_BOUNDS`, cooperativeness, speed-factor spread; where only one of
    the two periods sets one, the nearer period's) are interpolated piecewise-linearly
    (the stratified draw, the action step and the warm-up: the nearer period's)
    through the recorded periods placed at their ``congestion`` level, so a recorded period's level
    gives its own settings; level 1 is a jam: demand of the most congested period with the
    bottleneck at 4 m/s and one lane fewer.
    """
    if not 0.0 <= level <= 1.0:
        raise ValueError(f"--congestion must be in [0, 1], got {level}")
    recorded = sorted((p for (loc, _), p in PERIODS.items() if loc == location), key=lambda p: p.congestion)
    if not recorded:
        raise ValueError(f"unknown location {location!r}")
    first, last = recorded[0], recorded[-1]
    n_main = len(first.lane_share)
    free = dataclasses.replace(
        first, congestion=0.0, main_vph=first.main_vph * 0.55, onramp_vph=first.onramp_vph * 0.55,
        bottleneck_lanes=n_main, bottleneck_speed_mps=29.06,
    )
    jam = dataclasses.replace(
        last, congestion=1.0, bottleneck_lanes=max(1, last.bottleneck_lanes - 1), bottleneck_speed_mps=4.0,
    )
    knots = [free] + recorded + [jam]
    for lo, hi in zip(knots, knots[1:]):
        if lo.congestion <= level <= hi.congestion:
            w = 0.0 if hi.congestion == lo.congestion else (level - lo.congestion) / (hi.congestion - lo.congestion)
            break

    def mix(a: float, b: float) -> float:
        return (1 - w) * a + w * b

    def mix_exact(a: float, b: float) -> float:
        """:func:`mix` that gives ``a`` itself where both are equal (a written value stays as written)."""
        return a if a == b else mix(a, b)

    nearer = lo if w < 0.5 else hi

    def nearer_or_exact(a: float | None, b: float | None) -> float | None:
        """:func:`mix_exact` where both periods set it, else the nearer period's."""
        return mix_exact(a, b) if a is not None and b is not None else (a if w < 0.5 else b)

    def mix_or_nearer(a: float | None, b: float | None) -> float | None:
        """Interpolated where both periods set it, else the nearer period's (None: SUMO's default)."""
        return mix(a, b) if a is not None and b is not None else (a if w < 0.5 else b)

    return dataclasses.replace(
        lo,
        period=f"congestion-{level:.2f}",
        label=f"congestion level {level:.2f}",
        congestion=level,
        main_vph=mix(lo.main_vph, hi.main_vph),
        onramp_vph=mix(lo.onramp_vph, hi.onramp_vph),
        bottleneck_lanes=int(round(mix(lo.bottleneck_lanes, hi.bottleneck_lanes))),
        bottleneck_speed_mps=mix(lo.bottleneck_speed_mps, hi.bottleneck_speed_mps),
        hov_share=mix(lo.hov_share, hi.hov_share),
        offramp_share=mix(lo.offramp_share, hi.offramp_share),
        warmup_s=nearer.warmup_s,
        drivers=dataclasses.replace(
            lo.drivers,
            stratified=nearer.drivers.stratified,
            action_step_s=nearer.drivers.action_step_s,
            lc_speed_gain=(mix(lo.drivers.lc_speed_gain[0], hi.drivers.lc_speed_gain[0]), lo.drivers.lc_speed_gain[1]),
            **{k: mix_or_nearer(getattr(lo.drivers, k), getattr(hi.drivers, k)) for k in ("lc_keep_right", "lc_strategic")},
            **{k: nearer_or_exact(getattr(lo.drivers, k), getattr(hi.drivers, k)) for k in BEHAVIOUR_BOUNDS
               if k != "lateral_resolution_m"},
            lateral_resolution_m=nearer.drivers.lateral_resolution_m,
            lc_cooperative=tuple(mix_exact(a, b) for a, b in zip(lo.drivers.lc_cooperative, hi.drivers.lc_cooperative)),
            speed_factor=(lo.drivers.speed_factor[0], mix_exact(lo.drivers.speed_factor[1], hi.drivers.speed_factor[1])),
            idm_delta=mix(lo.drivers.idm_delta, hi.drivers.idm_delta),
            tau_s=(mix(lo.drivers.tau_s[0], hi.drivers.tau_s[0]), mix(lo.drivers.tau_s[1], hi.drivers.tau_s[1]))
            + tuple(lo.drivers.tau_s[2:]),
            min_gap_m=(mix(lo.drivers.min_gap_m[0], hi.drivers.min_gap_m[0]),) + tuple(lo.drivers.min_gap_m[1:])),
    )
