"""The libsumo functions the recording loop calls, without their Python call layer."""

from __future__ import annotations


def fast_getters(libsumo) -> tuple:
    """The functions the recording loop calls: ID lists, position and angle getters for
    vehicles and persons, the clock, the ego's route index and the step.

    The SWIG module's functions are the public ones minus a Python call layer (about 17 % of
    reading time); fall back to the public API if a libsumo build lacks them.
    """
    raw = getattr(libsumo, "_libsumo", None)
    names = (
        "vehicle_getIDList",
        "person_getIDList",
        "vehicle_getPosition",
        "vehicle_getAngle",
        "person_getPosition",
        "person_getAngle",
        "simulation_getTime",
        "vehicle_getRouteIndex",
        "simulation_step",
    )
    if raw is not None and all(hasattr(raw, n) for n in names):
        return tuple(getattr(raw, n) for n in names)
    V, P = libsumo.vehicle, libsumo.person
    return (
        V.getIDList,
        P.getIDList,
        V.getPosition,
        V.getAngle,
        P.getPosition,
        P.getAngle,
        libsumo.simulation.getTime,
        V.getRouteIndex,
        libsumo.simulationStep,
    )
