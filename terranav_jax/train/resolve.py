"""What a stage's config resolves to: its network (`net_config`) and its sensors
(`resolve_sensors`, `sensor_config`), the network's sizes filled into the sensors it reads."""

from __future__ import annotations

import dataclasses

from terranav_jax.train.config import ConfigError, RunConfig, StageConfig, _unknown


def net_config(cfg: RunConfig, stage: StageConfig):
    """The stage's NetConfig: preset + run-level overrides + stage overrides + modalities."""
    from terranav_jax.nets import NetConfig, get_preset

    fields = {f.name for f in dataclasses.fields(NetConfig)}
    for where, over in (("net", cfg.net), (f"stages.{stage.name}.net", stage.net)):
        for k in over:
            if k not in fields:
                raise _unknown(f"{where}.{k}", k, fields)
            if k == "modalities":
                raise ConfigError(f"{where}.modalities: set the stage's `modalities` key instead")
            if k == "num_actions":
                raise ConfigError(f"{where}.num_actions: the action set decides it (the stage's `lattice_reading`)")
    from terranav_jax.actions import READINGS, LatticeConfig, lattice_actions

    if stage.task.lattice_reading not in READINGS:
        raise ConfigError(f"stages.{stage.name}.lattice_reading: must be one of {list(READINGS)}, "
                          f"got {stage.task.lattice_reading!r}")
    try:
        num_actions = len(lattice_actions(LatticeConfig(reading=stage.task.lattice_reading)))
        return get_preset(cfg.net_preset, **{**cfg.net, **stage.net, "modalities": tuple(stage.task.modalities),
                                             "num_actions": num_actions})
    except KeyError as e:
        raise ConfigError(f"net_preset: {e.args[0]}") from None
    except (TypeError, ValueError) as e:
        raise ConfigError(f"net / stages.{stage.name}.net: {e}") from None


SENSOR_OF = {"image": "depth", "point": "points", "laser": "laser", "rgb": "rgb"}  # training -> sensor modality


def resolve_sensors(cfg: RunConfig, stage: StageConfig) -> dict:
    """The stage's `sensors` with the network's sizes filled in (unless set explicitly):
    {'preset': net_preset, 'depth' and 'rgb': {'height', 'width'} = net image_size, 'points':
    {'n_points'} = net num_points, 'laser': {'n_beams'} = net num_beams}. The resolved config then
    describes the env on its own."""
    sensed = [SENSOR_OF[m] for m in stage.task.modalities if m in SENSOR_OF]
    if not sensed:
        return dict(stage.sensors)
    net_cfg = net_config(cfg, stage)
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in stage.sensors.items()}
    out.setdefault("preset", cfg.net_preset)
    for cam in ("depth", "rgb"):
        if cam in sensed:
            d = out.setdefault(cam, {})
            if isinstance(d, dict):
                d.setdefault("height", int(net_cfg.image_size[0]))
                d.setdefault("width", int(net_cfg.image_size[1]))
    if "laser" in sensed:
        la = out.setdefault("laser", {})
        if isinstance(la, dict):
            la.setdefault("n_beams", int(net_cfg.num_beams))
    if "points" in sensed:
        p = out.setdefault("points", {})
        if isinstance(p, dict):
            p.setdefault("n_points", int(net_cfg.num_points))
    return out


def sensor_config(modalities: tuple[str, ...], overrides: dict):
    """The env's SensorConfig for the sensed modalities ('image' -> depth camera, 'point' ->
    local point cloud, 'laser' -> 10-beam laser scan, 'rgb' -> shaded RGB image). `overrides`
    is the stage's resolved `sensors` mapping: 'preset' (cpu / paper sensor defaults) and
    per-sensor field values ({'depth': {...}, 'points': {...}, 'laser': {...}, 'rgb': {...}})."""
    from terranav_jax.env.sensors import SensorConfig as cls

    wanted = tuple(SENSOR_OF[m] for m in modalities)
    overrides = dict(overrides or {})
    preset = overrides.pop("preset", "cpu")
    try:
        cfg = cls.make(modalities=wanted, preset=preset)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"sensors.preset: {e}") from None
    for name, over in overrides.items():
        if name not in SENSOR_OF.values():
            raise ConfigError(f"sensors.{name}: unknown key (known: preset, {', '.join(sorted(SENSOR_OF.values()))})")
        if not isinstance(over, dict):
            raise ConfigError(f"sensors.{name}: expected a mapping of {name} settings, got {over!r}")
        sub = getattr(cfg, name)
        if sub is None:
            raise ConfigError(f"sensors.{name}: this stage does not use that sensor (modalities {list(modalities)})")
        fields = {f.name for f in dataclasses.fields(sub)}
        for k in over:
            if k not in fields:
                raise _unknown(f"sensors.{name}.{k}", k, fields)
        try:
            cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(sub, **over)})
        except (TypeError, ValueError) as e:
            raise ConfigError(f"sensors.{name}: {e}") from None
    return cfg
