"""From flags to library inputs: options whose defaults and choices are the library's,
tracker names, and the few checks that belong to the command line itself.

The library validates its inputs (dataclasses at construction, functions on entry)
and its messages name the field; the command line passes the values on and maps
the field to the flag (:mod:`agiletrack.cli.errors`).  What stays here is what no
library call checks, or checks in words that name no field (marked where it is done).

Defaults the library defines are read from it on first use (:class:`LibraryDefault`),
not typed again; reading them imports the defining module, so ``agiletrack --help``
stays light and ``agiletrack VERB --help`` imports what the verb imports anyway.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect

import click


# ------------------------------------------------------------- library defaults
def library_value(ref: str):
    """The value ``ref`` names: ``"module:Owner.name"`` a field of dataclass ``Owner``
    (its default) or a parameter of function or class ``Owner`` (its default), or
    ``"module:NAME"`` a module attribute."""
    module, _, path = ref.partition(":")
    obj = importlib.import_module(module)
    *owner, name = path.split(".")
    for part in owner:
        obj = getattr(obj, part)
    if not owner:
        return getattr(obj, name)
    if dataclasses.is_dataclass(obj):
        f = {f.name: f for f in dataclasses.fields(obj)}[name]
        return f.default if f.default is not dataclasses.MISSING else f.default_factory()
    default = inspect.signature(obj).parameters[name].default
    if default is inspect.Parameter.empty:
        raise LookupError(f"{ref}: no default")
    return default


class LibraryDefault:
    """An option's default, read from the library on first use: ``show`` turns the
    library's value into the option's (``(0.0, 0.0)`` -> ``"0,0"``)."""

    def __init__(self, ref: str, show=None):
        self.ref = ref
        self.show = show
        self._value = None
        self._read = False

    def __call__(self):
        if not self._read:
            v = library_value(self.ref)
            self._value = v if self.show is None else self.show(v)
            self._read = True
        return self._value


class LibraryOption(click.Option):
    """A click option whose ``default`` may be a :class:`LibraryDefault` (shown in the
    help like a typed one), and whose help may say ``{}`` where ``help_default`` goes
    (an option left unset, the library applying its own default)."""

    def __init__(self, *decls, help_default: LibraryDefault | None = None, **attrs):
        super().__init__(*decls, **attrs)
        self.help_default = help_default

    def get_default(self, ctx, call: bool = True):
        value = super().get_default(ctx, call=call)
        return value() if isinstance(value, LibraryDefault) else value

    def get_help_record(self, ctx):
        if self.help_default is not None:
            self.help = self.help.format(self.help_default())
            self.help_default = None
        return super().get_help_record(ctx)


def option(*decls, **attrs):
    """``click.option`` with :class:`LibraryOption`."""
    return click.option(*decls, cls=LibraryOption, **attrs)


def comma_separated(values, number=str) -> str:
    return ",".join(number(v) for v in values)


def general(v) -> str:
    """``0.0`` as ``0``, ``1.5`` as ``1.5``."""
    return f"{v:g}"


def grouped(n: int) -> str:
    """``6000000`` as ``6 000 000``; below 10 000 ungrouped (``4096``)."""
    return f"{n:,}".replace(",", " ") if n >= 10_000 else str(n)


class LibraryChoice(click.Choice):
    """``click.Choice`` among the names the library lists (a tuple in its order, or an
    enum's values, ``sort``-ed if asked), read on first use."""

    def __init__(self, ref: str, *, sort: bool = False):
        # click.Choice.__init__ would store the choices now; they are read on first use
        self.ref = ref
        self.sort = sort
        self.case_sensitive = True
        self._choices = None

    @property
    def choices(self):
        if self._choices is None:
            v = library_value(self.ref)
            names = [m.value for m in v] if inspect.isclass(v) else list(v)
            self._choices = tuple(sorted(names) if self.sort else names)
        return self._choices


# ------------------------------------------------------------------- firmware
PRESETS = "agiletrack.core.presets"
SIM_CONFIG = "agiletrack.core.sim:SimConfig"
FIRMWARE_HELP = ("Firmware preset the simulated vehicles run: thesis (the thesis's model, "
                 "the reproduction's), legacy-2015 (tag 2015.08.1 as it runs) or current "
                 "(tag 2026.08, what a Crazyflie flashed with a release since 2025.09 runs; "
                 "the only one of cf21-brushless, its own build); "
                 "'agiletrack firmware show --firmware NAME' lists its constants.")


def preset_name(preset) -> str:
    """A :class:`~agiletrack.core.presets.FirmwarePreset` as its name (``"thesis"``);
    ``None`` (the vehicle's own default) in words."""
    if preset is None:
        return "thesis; current for cf21-brushless"
    return preset.name.value


def firmware_option(*, default_ref: str = f"{SIM_CONFIG}.firmware", documented: bool = True,
                    help_text: str = FIRMWARE_HELP):
    """``--firmware NAME``, NAME one of ``agiletrack.core.presets.PRESET_NAMES``; its
    default is the preset at ``default_ref`` (the simulator's: the vehicle's own).
    ``documented`` (the default): the option stays unset (``None``) and the help names
    the default that the library then applies itself; else it is that default."""
    choice = LibraryChoice(f"{PRESETS}:PRESET_NAMES")
    default = LibraryDefault(default_ref, lambda v: v if isinstance(v, str) else preset_name(v))
    if documented:
        return option("--firmware", type=choice, default=None,
                      help=help_text + " (default {})", help_default=default)
    return option("--firmware", type=choice, default=default, show_default=True,
                  help=help_text)


# ------------------------------------------------------------------- trackers
def _unknown_tracker(name: str) -> str | None:
    from agiletrack.control import CONTROLLERS
    if name in CONTROLLERS:
        return None
    return f"unknown controller {name!r}; choose from: {', '.join(sorted(CONTROLLERS))}"


class TrackerName(click.ParamType):
    """A tracker of the registry (``agiletrack.control.CONTROLLERS``), checked while
    parsing: an unknown name fails naming its flag, before any work."""

    name = "text"

    def convert(self, value, param, ctx):
        problem = _unknown_tracker(value)
        if problem:
            self.fail(problem, param, ctx)
        return value


class TrackerNames(click.ParamType):
    """Comma-separated tracker names (blanks dropped), each checked as
    :class:`TrackerName`."""

    name = "text"

    def convert(self, value, param, ctx):
        if isinstance(value, list):
            return value
        names = [c.strip() for c in value.split(",") if c.strip()]
        for name in names:
            problem = _unknown_tracker(name)
            if problem:
                self.fail(problem, param, ctx)
        return names


TRACKER = TrackerName()
TRACKERS = TrackerNames()


def policy_option(controller: str, policy) -> dict:
    """``--policy`` becomes the ppo factories' argument; for other trackers it is an error."""
    from agiletrack.control import POLICY_TRACKERS
    if policy is None:
        return {}
    if controller not in POLICY_TRACKERS:
        raise click.BadParameter(f"only the {' and '.join(POLICY_TRACKERS)} controllers take a "
                                 f"policy, not {controller!r}", param_hint="--policy")
    return {"policy": policy}


# --------------------------------------------------------------- other inputs
def _replay_ready(ctx, param, value):
    """Callback: with ``--html``, plotly (the ``replay`` extra) must import, before any
    work starts."""
    if value is not None:
        from agiletrack.core.errors import MissingExtraError
        from agiletrack.experiments.replay import require_plotly
        try:
            require_plotly()
        except MissingExtraError as exc:
            raise click.BadParameter(str(exc)) from None
    return value


def html_option(what: str):
    """``--html FILE``: the interactive 3-D replay of ``what`` (checked writable, and
    plotly present, when the command line is parsed)."""
    from agiletrack.cli.output import OutputPath
    return click.option("--html", "html_file", type=OutputPath(), default=None,
                        callback=_replay_ready,
                        help=f"Write an interactive 3-D replay of {what}: one HTML file that "
                             "opens in a browser with no network (extra 'replay').")


def positive_int(ctx, param, value):
    """Callback: a count >= 1 where the library's own check names no field."""
    if value is not None and value < 1:
        raise click.BadParameter(f"must be a positive integer, got {value}")
    return value


def check_seed(seed: int, flag: str = "--seed") -> None:
    """``--seed`` >= 0: ``thesis_trajectory`` refuses a negative seed in words that name
    no field, swarm's and avoid's random generators with numpy's own error."""
    if seed < 0:
        raise click.BadParameter(f"must be >= 0, got {seed}", param_hint=flag)


def parse_floats(text: str, n: int) -> list[float] | None:
    """``text`` as ``n`` comma-separated numbers, or ``None``."""
    try:
        v = [float(a) for a in text.split(",")]
    except ValueError:
        return None
    return v if len(v) == n else None


def plant_config(mass_scale: float, drag_scale: float, firmware=None, plant=None,
                 vehicle: str = "cf21"):
    """SimConfig whose plant differs from the nominal ``vehicle`` by the given factors
    (the vehicle's parameters check the scaled mass and area), its vehicles running
    the ``firmware`` preset (``None``: the vehicle's default) at that preset's main-loop
    rate, under the plant model ``plant`` (:func:`plant_choice`; default nominal)."""
    from agiletrack.core.params import vehicle_params
    from agiletrack.core.sim import SimConfig
    check_vehicle_firmware(vehicle, firmware)
    nominal = vehicle_params(vehicle)
    params = dataclasses.replace(nominal, mass_kg=nominal.mass_kg * mass_scale,
                                 effective_area_m2=nominal.effective_area_m2 * drag_scale)
    if plant is None:
        return SimConfig(params=params, firmware=firmware)
    return SimConfig(params=params, firmware=firmware, plant=plant)


# -------------------------------------------------------------------- vehicle
VEHICLE_HELP = ("The vehicle flown: cf21 (the Crazyflie 2.1 of the thesis) or cf21-brushless "
                "(the Crazyflie 2.1 Brushless, on its own build of the current firmware); the "
                "trackers believe in its nominal model. 'agiletrack limits --vehicle NAME' "
                "lists its limits; docs/vehicles.md.")


def vehicle_option(f=None, *, help_text: str = VEHICLE_HELP, unset: bool = False):
    """``--vehicle NAME``, NAME one of ``agiletrack.core.params.VEHICLE_NAMES``
    (default ``cf21``; with ``unset`` the option stays ``None`` unless given)."""
    def add(f):
        choice = LibraryChoice("agiletrack.core.params:VEHICLE_NAMES")
        # the default vehicle: the one CrazyflieParams() describes
        default = LibraryDefault("agiletrack.core.params:CRAZYFLIE.vehicle", lambda v: v.value)
        if unset:
            return option("--vehicle", type=choice, default=None,
                          help=help_text + " (default {})", help_default=default)(f)
        return option("--vehicle", type=choice, default=default, show_default=True,
                      help=help_text)(f)
    return add if f is None else add(f)


def vehicle_preset(vehicle: str, firmware):
    """The ``--vehicle``'s build of the ``--firmware`` preset (``None``: its default); a
    preset it has no build of is refused naming the flag."""
    from agiletrack.core.errors import ConfigError
    from agiletrack.core.presets import default_firmware, firmware_preset
    if firmware is None:
        return default_firmware(vehicle)
    try:
        return firmware_preset(firmware, vehicle)
    except ConfigError as exc:  # "firmware: the cf21-brushless has no ..."
        raise click.BadParameter(str(exc).partition(": ")[2], param_hint="--firmware") from None


def check_vehicle_firmware(vehicle: str, firmware) -> None:
    """A ``--firmware`` the ``--vehicle`` has no build of, refused naming the flag."""
    vehicle_preset(vehicle, firmware)


def vehicle_config(vehicle: str, firmware=None, **kwargs):
    """The ``SimConfig`` of the nominal ``vehicle`` running ``firmware`` (``None``: its
    default); ``kwargs`` are the config's other fields."""
    from agiletrack.core.params import vehicle_params
    from agiletrack.core.sim import SimConfig
    check_vehicle_firmware(vehicle, firmware)
    return SimConfig(params=vehicle_params(vehicle), firmware=firmware, **kwargs)


def vehicle_model(vehicle: str):
    """The nominal parameters of ``vehicle``: the model its trackers believe in."""
    from agiletrack.core.params import vehicle_params
    return vehicle_params(vehicle)


def load_checked(path: str, allow_infeasible: bool, params=None):
    """Load a trajectory file; refuse it if infeasible (for the vehicle ``params``,
    default the ``cf21``) unless allowed."""
    from agiletrack.reference.trajectory import TrajectoryError, check_feasibility, load_trajectory
    traj = load_trajectory(path)
    rep = check_feasibility(traj) if params is None else check_feasibility(traj, params)
    if not rep.feasible and not allow_infeasible:
        raise TrajectoryError(path, "trajectory",
                              f"infeasible: {rep.first_violation} "
                              "(slow it down with `agiletrack trajectory scale`, or pass "
                              "--allow-infeasible)")
    return traj, rep


# ---------------------------------------------------------------------- plant
PLANT_HELP = ("Plant file (TOML or JSON; fixed values or distributions drawn per vehicle): "
              "how the flown vehicle, its radio link and its sensing differ from the nominal "
              "model the trackers believe in (latency, noise, motors, mass, wind; "
              "docs/robustness.md).")
DOMAIN_HELP = ("A named domain (nominal, realistic: a Crazyflie 2.1 in a motion-capture lab) "
               "or a plant file, drawn per vehicle; docs/robustness.md. An alternative to "
               "--plant.")


def plant_options(f=None, *, extra: str = "", default_help: str = "the nominal plant",
                  help_default: LibraryDefault | None = None):
    """``--plant FILE`` and ``--domain NAME|FILE`` (read with :func:`plant_choice`);
    ``extra`` is said after ``--plant``'s help (what the verb does with the plant),
    then the default, ``default_help`` (``{}`` there: ``help_default``'s value)."""
    def add(f):
        f = click.option("--domain", "domain", type=str, default=None, metavar="NAME|FILE",
                         help=DOMAIN_HELP)(f)
        text = PLANT_HELP + (f" {extra}" if extra else "") + f" Default: {default_help}."
        if help_default is None:
            return click.option("--plant", "plant_file", type=str, default=None,
                                metavar="FILE", help=text)(f)
        return option("--plant", "plant_file", type=str, default=None, metavar="FILE",
                      help=text, help_default=help_default)(f)
    return add if f is None else add(f)


def plant_choice(plant_file: str | None, domain: str | None, *, unset="nominal"):
    """The :class:`~agiletrack.core.plant.PlantModel` of ``--plant`` / ``--domain``
    (both unset: the nominal plant, or ``None`` with ``unset=None``, the library then
    applying its own default; both set: a usage error).  A bad file is the
    library's one line naming the file, the key and the problem.  A file that names
    no plant (``name`` left out) is named after the file (``lab.toml``: ``lab``), so
    that the documents recording it do not call it ``nominal``."""
    import dataclasses as dc
    from pathlib import Path

    from agiletrack.core.plant import DOMAINS, NOMINAL, load_plant
    if plant_file is not None and domain is not None:
        raise click.UsageError("--plant and --domain are alternatives; give one of them")
    if plant_file is None and domain is None:
        return NOMINAL if unset == "nominal" else None
    if domain is not None and domain in DOMAINS:
        return DOMAINS[domain]
    path = plant_file if plant_file is not None else domain
    p = Path(path)
    if not (p.suffix.lower() in (".toml", ".json") or p.exists()):
        if plant_file is not None and plant_file in DOMAINS:
            raise click.BadParameter(f"{plant_file!r} is a named domain, not a file; pass "
                                     f"--domain {plant_file}", param_hint="--plant")
        if domain is not None:
            raise click.BadParameter(
                f"unknown domain {domain!r}; choose from: {', '.join(DOMAINS)}, or a .toml / "
                ".json plant file", param_hint="--domain")
    model = load_plant(p)
    if model.name == NOMINAL.name and model != NOMINAL:
        model = dc.replace(model, name=p.stem)
    return model


def plant_record(model, seed=None) -> dict:
    """:func:`agiletrack.core.plant.plant_record` (imported on use)."""
    from agiletrack.core.plant import plant_record as record
    return record(model, seed)


# ------------------------------------------------------------- where the work runs
CLUSTER = "agiletrack.experiments.cluster"


def cluster_options(f):
    """``--backend``, ``--address``, ``--shard-runs``, ``--resume`` (docs/cluster.md):
    the command's ``backend, address, shard_runs, resume`` arguments."""
    f = click.option("--resume", is_flag=True,
                     help="Keep the finished shards of the same job (the report folder's "
                          "shards/) and run only the missing ones.")(f)
    f = option("--shard-runs", type=click.IntRange(min=1), default=None,
               help="Runs (avoid: trials) per shard, one batched simulator call each "
                    "(default: a whole batch on local, {} on ray).",
               help_default=LibraryDefault(f"{CLUSTER}:DEFAULT_RAY_SHARD_RUNS"))(f)
    f = click.option("--address", default=None, metavar="HOST:PORT",
                     help="A running Ray head to join (ray start --head); default: Ray "
                          "starts on this machine and stops afterwards.")(f)
    f = option("--backend", type=LibraryChoice(f"{CLUSTER}:BACKEND_NAMES"),
               default=LibraryDefault(f"{CLUSTER}:ClusterConfig.backend", lambda b: b.value),
               show_default=True,
               help="local: this process; ray: shards as Ray tasks "
                    '(pip install "agiletrack[cluster]").')(f)
    return f


def cluster_config(backend: str, address, shard_runs):
    """The :class:`~agiletrack.experiments.cluster.ClusterConfig` of the flags; Ray's
    presence checked before any work (the missing extra named)."""
    from agiletrack.experiments.cluster import ClusterConfig, check_reachable, require_ray
    if address is not None and backend != "ray":
        raise click.BadParameter("only with --backend ray", param_hint="--address")
    cluster = ClusterConfig(backend=backend, address=address, shard_runs=shard_runs)
    if backend == "ray":
        require_ray()
        if address is not None:
            check_reachable(address)
    return cluster
