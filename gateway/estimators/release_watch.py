"""Release watch: a floor under the UKF's estimate while PS4 shows the piston retracting.

When the solenoid current falls through its dead band the valve vents the clutch, and the
return spring pushes the piston back to its stop. While it moves the chamber stays near
the spring's pressure (preload over piston area, 0.1 MPa nominal), and the oil it pushes
out through the valve to tank holds PS4 some 25-35 kPa above zero on the default rig.
Once the piston is on its stop the flow ends: PS4 falls to zero within a few ms, and the
clutch pressure with it.

The reduced model's piston retracts faster than the rig's wherever its orifice and
damping are off (on the default rig it reaches its stop up to 40 ms early). There the
UKF's sigma points are clamped on the stop, its piston std collapses and it cannot move
the piston back: p_c, and the estimate, drop to zero while the rig's chamber is still at
the spring's 0.1 MPa (docs/estimators.md, "Release watch"). PS4 tells the difference:
while it stays above ``flow_threshold`` the piston is still retracting, whatever the
model's piston does.

So once the current is below the dead band with the piston stroked, the watch keeps the
last estimate the filter made while its piston was still off its stop (at most the nominal
spring pressure) as a floor under the estimate, from the tick the filter's piston reaches
its stop until PS4 falls to ``flow_threshold`` or below, for at most ``hold_max``, or
until the current rises to ``current_on``: then the valve feeds the clutch again, and
PS4 is its output, no longer the return flow. The watch starts on the current's level,
not on its crossing, and ends only ``current_on`` above it: a current ramped down to the
dead band's edge (the sine's end) crosses it back and forth on the driver's ripple. The
time limit keeps a PS4 offset (a sensor fault) from holding the floor for good. The watch
changes only the estimate sent: the filter's state, covariance, gates and alarms are its
own. The compiled backend does the same in
:func:`clutch_gateway.gateway.estimators.ukf_kernel.ukf_step`; this class is the
``filterpy`` backend's, and the oracle of the tests.
"""

from __future__ import annotations

#: A piston estimate (mm) farther off its stop than this still strokes: its chamber is at
#: the spring's pressure. Over the last 0.01 mm the model's p_c falls to p_o's within a ms.
STROKING = 0.01


class ReleaseWatch:
    """Floor under the UKF's estimate while PS4 shows the piston retracting (module docstring).

    Parameters
    ----------
    current_off : float
        Solenoid current below which the valve vents the clutch, A (the dead band).
    current_on : float
        Solenoid current at or above which the valve feeds the clutch again, A (above
        ``current_off`` by more than the driver's ripple).
    flow_threshold : float
        PS4 at or below which the retraction has ended, MPa.
    spring_pressure : float
        The nominal return spring's preload over the piston area, MPa: the highest floor.
    arm_stroke : float
        Piston position (mm) beyond which a release is watched: a piston near its stop
        has nothing to retract.
    hold_max : float
        Longest the floor is held, s.

    Attributes
    ----------
    armed : bool
        Whether a release is being watched.
    held : bool
        Whether the last estimate was raised to the floor.
    level : float
        The floor, MPa.
    """

    def __init__(self, current_off: float, current_on: float, flow_threshold: float, spring_pressure: float,
                 arm_stroke: float, hold_max: float) -> None:
        self.current_off = current_off
        self.current_on = current_on
        self.flow_threshold = flow_threshold
        self.spring_pressure = spring_pressure
        self.arm_stroke = arm_stroke
        self.hold_max = hold_max
        self.armed = False
        self.held = False
        self.level = spring_pressure
        self._held_for = 0.0

    def update(self, current: float, z: float | None, piston: float, pressure: float, dt: float) -> float:
        """The estimate to send (MPa) for the filter's ``pressure`` after this tick.

        Parameters
        ----------
        current : float
            This tick's solenoid current, A (NaN compares as not below the dead band).
        z : float or None
            This tick's PS4, MPa; None when it is no new sample (the watch holds on).
        piston : float
            The filter's piston position after the tick, mm.
        pressure : float
            The filter's estimate of p_c after the tick, MPa.
        dt : float
            The tick's interval, s.
        """
        if current >= self.current_on:
            self.armed = False
        elif current < self.current_off and piston > self.arm_stroke and not self.armed:
            self.armed, self.level, self._held_for = True, self.spring_pressure, 0.0
        self.held = False
        if not self.armed:
            return pressure
        if (z is not None and z <= self.flow_threshold) or self._held_for > self.hold_max:
            self.armed = False
            return pressure
        if piston > STROKING:
            self.level = min(pressure, self.spring_pressure)
            return pressure
        self._held_for += dt
        self.held = pressure < self.level
        return max(pressure, self.level)
