"""Chemistry of the simulated lab: the magnetite titration, the heating mantle, gold reduction.

Every model that depends on time reads an injected clock (an object with ``now() -> seconds``)
and integrates exactly between two reads, so a simulated clock may jump hours at once.

Units: volumes in mL, amounts in mol, concentrations in mol/L, temperatures in degC, times in s.

Titration of FeSO4 with NaOH (``TitrationModel``)
-------------------------------------------------
The paper titrates 100 mL of 0.45 M FeSO4 with 0.45 M NaOH in 4 mL additions and finds two
inflections, near pH 4.2 and 10.4, and stops at pH 12. The model is a charge balance,

    [Na+] + [H+] = [OH-] + sum_i  P_i / V * f_i(pH),      f_i = 1 / (1 + 10**(pKa_i - pH))

solved for pH by bisection, with V the total volume (100 mL + added NaOH; volumes add). Each
proton-releasing process is treated as a pool ``P_i`` (mol of OH- it consumes) that behaves as
a monoprotic acid with an apparent pKa:

- **ferric pool**: the Fe(III) already in an aerated FeSO4 solution hydrolyses to goethite,
  Fe3+ + 2 H2O -> FeOOH + 3 H+, three OH- per Fe(III). Default 3 % of the iron is Fe(III)
  (4.05 mmol OH-, 9 mL of base), apparent pKa 2.5. This is the "immediate" first inflection.
- **ferrous pool**: Fe2+ + 2 OH- -> Fe(OH)2, which with the goethite gives magnetite; two OH-
  per Fe(II) (87.3 mmol OH-, 194 mL of base), apparent pKa 7.4.

Both pools together take 91.4 mmol OH-, i.e. 203 mL of 0.45 M NaOH: Fe2+ + 2 OH- alone would
need 200 mL for 0.045 mol of iron; the 3 % Fe(III) takes 3 OH- instead of 2. Past that point,
free OH- raises the pH to 12 at about 210 mL. With these defaults the maxima of dpH/dV fall at
pH 4.3 (9 mL) and pH 10.4 (203 mL), and the starting pH is 2.0 (an aged, partly oxidised
solution; a fresh one is nearer 3, which this two-pool model cannot give together with a first
inflection at 4.2). Activities are taken as concentrations and
pKw as 14.0 (25 degC); at 45 degC pKw is nearer 13.4, which would move the pH-12 point later
by about 20 mL (pass ``pkw=13.4`` to see it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bt_lab.clock import WallClock
from bt_lab.drivers.colour import lab_to_linear_rgb, linear_rgb_to_lab

Lab = tuple[float, float, float]

WATER_HEAT_CAPACITY_J_PER_ML_K = 4.18  # J / (mL K), water at about 1 g/mL


# --------------------------------------------------------------------------- titration


@dataclass(frozen=True)
class TitrationModel:
    """pH of FeSO4 titrated with NaOH, as a function of the NaOH volume added (mL).

    Defaults are the paper's magnetite run: 100 mL of 0.45 M FeSO4, 0.45 M NaOH. See the module
    docstring for the pools, their numbers and what the model assumes.
    """

    iron_volume_ml: float = 100.0
    iron_concentration_m: float = 0.45
    base_concentration_m: float = 0.45
    ferric_fraction: float = 0.03
    pka_ferric: float = 2.5
    pka_ferrous: float = 7.4
    pkw: float = 14.0

    def __post_init__(self):
        if self.iron_volume_ml <= 0 or self.iron_concentration_m <= 0 or self.base_concentration_m <= 0:
            raise ValueError("titration volumes and concentrations must be positive")
        if not 0.0 <= self.ferric_fraction <= 1.0:
            raise ValueError(f"ferric_fraction must lie in [0, 1], got {self.ferric_fraction}")

    @property
    def iron_mol(self) -> float:
        """Total iron in the flask, mol."""
        return self.iron_volume_ml * 1e-3 * self.iron_concentration_m

    @property
    def ferric_pool_mol(self) -> float:
        """OH- taken by hydrolysis of Fe(III) to FeOOH (3 per Fe), mol."""
        return 3.0 * self.ferric_fraction * self.iron_mol

    @property
    def ferrous_pool_mol(self) -> float:
        """OH- taken by Fe(II) -> Fe(OH)2 (2 per Fe), mol."""
        return 2.0 * (1.0 - self.ferric_fraction) * self.iron_mol

    @property
    def equivalence_volumes_ml(self) -> tuple[float, float]:
        """NaOH volumes (mL) that neutralise the ferric pool, then both pools."""
        per_ml = self.base_concentration_m * 1e-3
        first = self.ferric_pool_mol / per_ml
        return first, (self.ferric_pool_mol + self.ferrous_pool_mol) / per_ml

    def ph(self, naoh_added_ml):
        """pH after adding ``naoh_added_ml`` mL of base (float or array, >= 0)."""
        v = np.asarray(naoh_added_ml, dtype=float)
        if np.any(v < 0) or not np.all(np.isfinite(v)):
            raise ValueError(f"added NaOH volume must be finite and >= 0 mL, got {naoh_added_ml!r}")
        volume_l = (self.iron_volume_ml + v) * 1e-3
        sodium = self.base_concentration_m * v * 1e-3 / volume_l
        p1 = self.ferric_pool_mol / volume_l
        p2 = self.ferrous_pool_mol / volume_l
        lo = np.full(v.shape, -2.0)
        hi = np.full(v.shape, 16.0)
        # The residual rises monotonically with pH; 60 halvings give ~1e-17 pH units.
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            residual = (
                sodium
                + 10.0**-mid
                - 10.0 ** (mid - self.pkw)
                - p1 / (1.0 + 10.0 ** (self.pka_ferric - mid))
                - p2 / (1.0 + 10.0 ** (self.pka_ferrous - mid))
            )
            below = residual > 0
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        out = 0.5 * (lo + hi)
        return float(out) if out.ndim == 0 else out


@dataclass
class TitrationFlask:
    """The round-bottom flask during the titration: a model plus the NaOH added so far (mL).

    ``add_naoh`` is what a simulated dispense into the flask calls; ``ph()`` is the truth a
    simulated pH probe reads.
    """

    model: TitrationModel = field(default_factory=TitrationModel)
    naoh_added_ml: float = 0.0

    def add_naoh(self, volume_ml: float) -> None:
        if not math.isfinite(volume_ml) or volume_ml < 0:
            raise ValueError(f"a dispensed volume must be finite and >= 0 mL, got {volume_ml!r}")
        self.naoh_added_ml += float(volume_ml)

    def ph(self) -> float:
        return self.model.ph(self.naoh_added_ml)


# --------------------------------------------------------------------------- heating


class HeatingMantle:
    """A heating mantle and its flask under the heater relay: a first-order thermal model.

        C dT/dt = P * relay - G (T - T_room)

    ``C`` is the heat capacity of flask, liquid and the mantle's inner shell (J/K), ``P`` the
    heater power reaching the flask (W), ``G`` the loss conductance to the room (W/K). The time
    constant is tau = C / G and, with the relay on, T tends to T_room + P / G. Between two clock
    reads with the relay unchanged the solution is exact:
    T(t) = T_inf + (T(t0) - T_inf) * exp(-(t - t0) / tau).

    Defaults: 100 mL of solution in a 500 mL flask (C = 1000 J/K: 418 water, ~210 glass, the
    rest the mantle's shell), G = 0.5 W/K, P = 30 W: tau = 2000 s (33 min), T_inf = 82 degC from
    22 degC, 1.8 K/min at the start; 45 degC is reached after about 16 min. With the relay off
    it cools back towards the room with the same tau. ``add_liquid`` mixes in liquid (the NaOH
    additions) and raises C.
    """

    def __init__(
        self,
        clock=None,
        room_temperature_c: float = 22.0,
        heat_capacity_j_per_k: float = 1000.0,
        loss_w_per_k: float = 0.5,
        heater_power_w: float = 30.0,
        temperature_c: float | None = None,
    ):
        if heat_capacity_j_per_k <= 0 or loss_w_per_k <= 0 or heater_power_w < 0:
            raise ValueError("heat capacity and loss conductance must be > 0, heater power >= 0")
        self._clock = clock if clock is not None else WallClock()
        self.room_temperature_c = float(room_temperature_c)
        self.heat_capacity_j_per_k = float(heat_capacity_j_per_k)
        self.loss_w_per_k = float(loss_w_per_k)
        self.heater_power_w = float(heater_power_w)
        self._temperature_c = float(room_temperature_c if temperature_c is None else temperature_c)
        self._relay_on = False
        self._t = self._clock.now()

    @property
    def time_constant_s(self) -> float:
        """tau = C / G, seconds."""
        return self.heat_capacity_j_per_k / self.loss_w_per_k

    @property
    def relay_on(self) -> bool:
        return self._relay_on

    def _asymptote_c(self, relay_on: bool) -> float:
        gain = self.heater_power_w / self.loss_w_per_k if relay_on else 0.0
        return self.room_temperature_c + gain

    def _advance(self, to_s: float | None = None) -> None:
        now = self._clock.now() if to_s is None else float(to_s)
        dt = now - self._t
        if dt > 0:
            t_inf = self._asymptote_c(self._relay_on)
            self._temperature_c = t_inf + (self._temperature_c - t_inf) * math.exp(-dt / self.time_constant_s)
        self._t = max(self._t, now)

    def set_relay(self, on: bool, at_s: float | None = None) -> None:
        """Switch the heater relay now, or at clock time ``at_s`` (not earlier than the last
        read: an emulator's relay callback passes the time the firmware switched it).
        The state until then is integrated with the old setting."""
        self._advance(at_s)
        self._relay_on = bool(on)

    def temperature_c(self) -> float:
        """The flask's temperature now, degC."""
        self._advance()
        return self._temperature_c

    def add_liquid(self, volume_ml: float, temperature_c: float | None = None) -> None:
        """Mix ``volume_ml`` of water-like liquid at ``temperature_c`` (default: room) into the flask."""
        if not math.isfinite(volume_ml) or volume_ml < 0:
            raise ValueError(f"volume must be finite and >= 0 mL, got {volume_ml!r}")
        self._advance()
        t_in = self.room_temperature_c if temperature_c is None else float(temperature_c)
        c_in = WATER_HEAT_CAPACITY_J_PER_ML_K * volume_ml
        total = self.heat_capacity_j_per_k + c_in
        self._temperature_c = (self.heat_capacity_j_per_k * self._temperature_c + c_in * t_in) / total
        self.heat_capacity_j_per_k = total

    def time_to_reach_s(self, target_c: float) -> float:
        """Seconds from now until ``target_c`` with the relay as it is; ``inf`` if never."""
        t_now = self.temperature_c()
        t_inf = self._asymptote_c(self._relay_on)
        if t_now == target_c:
            return 0.0
        if (target_c - t_now) * (t_inf - t_now) <= 0 or abs(target_c - t_inf) >= abs(t_now - t_inf):
            return math.inf
        return self.time_constant_s * math.log((t_now - t_inf) / (target_c - t_inf))


# --------------------------------------------------------------------------- gold


#: Colour of KAuCl4 in polysorbate 80 before reduction: pale yellow (CIELAB, D65).
GOLD_START_LAB: Lab = (92.0, -5.0, 32.0)
#: Colour of the finished colloid, ~20 nm particles absorbing near 520 nm: ruby red.
GOLD_END_LAB: Lab = (38.0, 58.0, 30.0)


#: The paper's gold recipe (its Methods; docs/chemistry.md): 4 mL of 0.4 mM KAuCl4 and 10 mL of 1 wt% T-80 per
#: vial, at room temperature. The rate constants of ``GoldReduction`` are given for this mixture.
REFERENCE_KAUCL4_ML, REFERENCE_T80_ML = 4.0, 10.0
REFERENCE_KAUCL4_MM, REFERENCE_T80_WT_PCT = 0.4, 1.0
REFERENCE_TEMPERATURE_C = 22.0
#: Apparent activation energy of the reduction (J/mol): an assumption (docs/chemistry.md), typical of
#: surfactant and citrate reductions of Au(III) (40-60 kJ/mol); it makes 10 K about 2x.
GOLD_ACTIVATION_J_PER_MOL = 50_000.0
GAS_CONSTANT_J_PER_MOL_K = 8.314


@dataclass(frozen=True)
class GoldMix:
    """What a gold vial holds: ``kaucl4_ml`` of a ``kaucl4_mm`` (mM) stock, ``t80_ml`` of a ``t80_wt_pct``
    (wt %) polysorbate 80 stock and ``other_ml`` of anything else (water-like, it only dilutes); volumes add.
    The default is the paper's recipe."""

    kaucl4_ml: float = REFERENCE_KAUCL4_ML
    t80_ml: float = REFERENCE_T80_ML
    kaucl4_mm: float = REFERENCE_KAUCL4_MM
    t80_wt_pct: float = REFERENCE_T80_WT_PCT
    other_ml: float = 0.0

    def __post_init__(self):
        for name in ("kaucl4_ml", "t80_ml", "kaucl4_mm", "t80_wt_pct", "other_ml"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.volume_ml <= 0:
            raise ValueError("a gold mix needs some liquid")

    @property
    def volume_ml(self) -> float:
        return self.kaucl4_ml + self.t80_ml + self.other_ml

    @property
    def gold_mm(self) -> float:
        """Au(III) at the start, mM in the vial (reduced or not)."""
        return self.kaucl4_mm * self.kaucl4_ml / self.volume_ml

    @property
    def t80_wt_pct_in_vial(self) -> float:
        return self.t80_wt_pct * self.t80_ml / self.volume_ml

    @property
    def gold_umol(self) -> float:
        """Au in the vial, micromol."""
        return self.kaucl4_mm * self.kaucl4_ml


REFERENCE_MIX = GoldMix()


def _absorbance(lab: Lab) -> np.ndarray:
    transmittance = np.clip(lab_to_linear_rgb(np.asarray(lab, dtype=float)), 1e-4, 1.0)
    return -np.log10(transmittance)


def gold_colour_lab(progress: float, start_lab: Lab = GOLD_START_LAB, end_lab: Lab = GOLD_END_LAB,
                    concentration_factor: float = 1.0) -> Lab:
    """Colour (CIELAB) of the gold solution at reaction progress 0..1 (fraction of Au(III) reduced).

    Beer-Lambert: the absorbances (per linear RGB channel, under white light) of Au(III) and of
    the colloid add in proportion to how much of each there is, so the solution's absorbance is
    c ((1 - x) A_start + x A_end) and its transmitted colour 10**-A, with ``concentration_factor`` c
    the gold concentration over the paper recipe's (``GoldMix.gold_mm / REFERENCE_MIX.gold_mm``):
    more gold, a deeper colour; none, clear water.
    """
    x = min(max(float(progress), 0.0), 1.0)
    c = max(float(concentration_factor), 0.0)
    absorbance = c * ((1.0 - x) * _absorbance(start_lab) + x * _absorbance(end_lab))
    lab = linear_rgb_to_lab(10.0**-absorbance)
    return (float(lab[0]), float(lab[1]), float(lab[2]))


class GoldReduction:
    """Reduction of Au(III) by polysorbate 80 in one vial, with the Finke-Watzky kinetics.

    Slow nucleation A -> B (rate k1 * a) then autocatalytic growth on the particles,
    A + B -> 2B (rate k2 * a * (1 - a)), with ``a`` the fraction of Au(III) left. Then
    1/a obeys a linear ODE, d(1/a)/dt = K (1/a) - k2 with K = k1 + k2, so between two clock
    reads with the conditions unchanged a is exact:
    1/a(t) = k2/K + (1/a(t0) - k2/K) exp(K (t - t0)).

    ``k_nucleation_per_s`` and ``k_growth_per_s`` are the rates of the paper's mixture (``REFERENCE_MIX``)
    at 22 degC, unstirred. The conditions scale them (docs/chemistry.md):

    - nucleation is first order in T-80 (the reducer: "the slow reduction of the Au3+ ions is mediated
      entirely by the availability of polysorbate 80", the paper), k1 ~ [T-80]; no T-80, no reaction;
    - growth is Finke-Watzky's bimolecular A + B in concentrations, in fractions k2 ~ [Au]0, and it
      too needs the reducer ("incoming gold ions ... were slowly coordinated by polysorbate 80 onto the
      surfaces of the growing nanoclusters and were consequently reduced"): k2 ~ [Au]0 [T-80];
    - both follow Arrhenius with ``GOLD_ACTIVATION_J_PER_MOL`` about 22 degC (``temperature_c``);
    - stirring brings Au(III) to the growing particles faster (the reaction is diffusion limited,
      the paper notes): both rates times ``stirring_factor``.

    Defaults, for the paper's mixture: unstirred, half the gold is reduced at 3.0 h and 90 % at 5.3 h;
    stirred (x2.5), 1.2 h and 2.1 h. So the stirred vial turns first, and both go from pale yellow to
    ruby red within the 5 h protocol. ``set_mix`` (liquid added), ``set_stirred`` and ``set_temperature``
    change the conditions from a clock time on.
    """

    def __init__(
        self,
        clock=None,
        stirred: bool = False,
        k_nucleation_per_s: float = 1.5e-5,
        k_growth_per_s: float = 2.5e-4,
        stirring_factor: float = 2.5,
        start_time_s: float | None = None,
        mix: GoldMix = REFERENCE_MIX,
        temperature_c: float = REFERENCE_TEMPERATURE_C,
    ):
        if k_nucleation_per_s <= 0 or k_growth_per_s < 0 or stirring_factor <= 0:
            raise ValueError("rate constants must be > 0 (growth >= 0), stirring_factor > 0")
        self._clock = clock if clock is not None else WallClock()
        self.k_nucleation_per_s = float(k_nucleation_per_s)
        self.k_growth_per_s = float(k_growth_per_s)
        self.stirring_factor = float(stirring_factor)
        self._stirred = bool(stirred)
        self._mix = mix
        self._temperature_c = _check_temperature(temperature_c)
        self._t = self._clock.now() if start_time_s is None else float(start_time_s)
        self._remaining = 1.0  # fraction of Au(III) left, a

    @property
    def stirred(self) -> bool:
        return self._stirred

    @property
    def mix(self) -> GoldMix:
        return self._mix

    @property
    def temperature_c(self) -> float:
        return self._temperature_c

    def rates_per_s(self) -> tuple[float, float]:
        """(k1, k2) in the vial's conditions now, 1/s."""
        f = self.stirring_factor if self._stirred else 1.0
        kelvin = self._temperature_c + 273.15
        arrhenius = math.exp(-GOLD_ACTIVATION_J_PER_MOL / GAS_CONSTANT_J_PER_MOL_K
                             * (1.0 / kelvin - 1.0 / (REFERENCE_TEMPERATURE_C + 273.15)))
        t80 = self._mix.t80_wt_pct_in_vial / REFERENCE_MIX.t80_wt_pct_in_vial
        gold = self._mix.gold_mm / REFERENCE_MIX.gold_mm
        return self.k_nucleation_per_s * f * arrhenius * t80, self.k_growth_per_s * f * arrhenius * gold * t80

    def _advance(self, to_s: float | None = None) -> None:
        now = self._clock.now() if to_s is None else float(to_s)
        dt = now - self._t
        if dt <= 0:
            return
        k1, k2 = self.rates_per_s()
        total = k1 + k2
        exponent = total * dt
        inverse = 1.0 / self._remaining
        if k1 <= 0.0:  # no reducer: nothing nucleates, and without particles nothing grows
            pass
        elif exponent > 700.0:  # exp overflows: the gold is all reduced
            self._remaining = 0.0
        else:
            inverse = k2 / total + (inverse - k2 / total) * math.exp(exponent)
            self._remaining = 1.0 / inverse
        self._remaining = max(self._remaining, 1e-300)
        self._t = now

    def set_stirred(self, stirred: bool, at_s: float | None = None) -> None:
        """Start or stop stirring now (or at clock time ``at_s``); the progress until then
        uses the old setting."""
        self._advance(at_s)
        self._stirred = bool(stirred)

    def set_temperature(self, temperature_c: float, at_s: float | None = None) -> None:
        """The vial is at ``temperature_c`` from now (or clock time ``at_s``) on."""
        temperature_c = _check_temperature(temperature_c)
        self._advance(at_s)
        self._temperature_c = temperature_c

    def set_mix(self, mix: GoldMix, at_s: float | None = None) -> None:
        """Liquid was added: the vial holds ``mix`` from now (or ``at_s``) on. The gold already reduced
        stays reduced (as particles); added KAuCl4 is unreduced."""
        self._advance(at_s)
        reduced_umol = (1.0 - self._remaining) * self._mix.gold_umol
        total = mix.gold_umol
        self._remaining = 1.0 if total <= 0 else min(max(1.0 - reduced_umol / total, 1e-300), 1.0)
        self._mix = mix

    def progress(self) -> float:
        """Fraction of the gold reduced, 0..1, now (0 before the start time)."""
        self._advance()
        return 1.0 - self._remaining

    def colour_lab(self) -> Lab:
        """The solution's colour now (CIELAB, D65)."""
        return gold_colour_lab(self.progress(),
                               concentration_factor=self._mix.gold_mm / REFERENCE_MIX.gold_mm)


def _check_temperature(temperature_c: float) -> float:
    t = float(temperature_c)
    if not math.isfinite(t) or not 0.0 <= t <= 100.0:
        raise ValueError(f"a gold vial's temperature must lie in 0..100 degC (liquid water), got {temperature_c!r}")
    return t


# --------------------------------------------------------------------------- the response tables


def response_tables() -> str:
    """The tables of docs/chemistry.md: how the gold vial and the titration answer the recipe
    (``python -m bt_lab.sim.chemistry`` prints them)."""
    from bt_lab.clock import SimulatedClock
    from bt_lab.drivers.colour import delta_e
    from bt_lab.drivers.titration import find_inflections

    def half_time_h(**kw) -> float:
        lo, hi = 0.0, 200 * 3600.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            clock = SimulatedClock()
            vial = GoldReduction(clock, **kw)
            clock.advance_to(mid)
            lo, hi = (mid, hi) if vial.progress() < 0.5 else (lo, mid)
        return hi / 3600.0

    def after(hours, **kw):
        clock = SimulatedClock()
        vial = GoldReduction(clock, **kw)
        start = vial.colour_lab()
        clock.advance_to(hours * 3600.0)
        return vial.progress(), vial.colour_lab(), float(delta_e(start, vial.colour_lab()))

    lines = ["| vial | half reduced | reduced at 1 h / 5 h | colour at 5 h (L, a, b) | delta E 0 -> 5 h |",
             "| --- | --- | --- | --- | --- |"]
    rows: list[tuple[str, dict[str, Any]]] = [
                      ("paper: 4 mL KAuCl4 + 10 mL T-80, 22 degC", {}), ("stirred", {"stirred": True}),
                      ("2 mL KAuCl4", {"mix": GoldMix(kaucl4_ml=2.0)}),
                      ("6 mL KAuCl4", {"mix": GoldMix(kaucl4_ml=6.0)}),
                      ("2 mL T-80", {"mix": GoldMix(t80_ml=2.0)}), ("20 mL T-80", {"mix": GoldMix(t80_ml=20.0)}),
                      ("no T-80", {"mix": GoldMix(t80_ml=0.0)}), ("10 degC", {"temperature_c": 10.0}),
                      ("40 degC", {"temperature_c": 40.0})]
    for label, kw in rows:
        half = half_time_h(**kw)
        p1 = after(1, **kw)[0]
        p5, lab5, change = after(5, **kw)
        lines.append(f"| {label} | {'never' if half > 199 else f'{half:.1f} h'} | {100 * p1:.0f} % / "
                     f"{100 * p5:.0f} % | ({lab5[0]:.0f}, {lab5[1]:.0f}, {lab5[2]:.0f}) | {change:.1f} |")
    lines += ["", "| flask | base at pH 12 | inflections (pH at mL) |", "| --- | --- | --- |"]
    for label, model in [("paper: 100 mL 0.45 M FeSO4, 0.45 M NaOH", TitrationModel()),
                         ("50 mL FeSO4", TitrationModel(iron_volume_ml=50.0)),
                         ("0.90 M NaOH", TitrationModel(base_concentration_m=0.9)),
                         ("0.30 M FeSO4", TitrationModel(iron_concentration_m=0.3))]:
        volumes = np.arange(0.0, 400.0, 4.0)
        ph = model.ph(volumes)
        found = ", ".join(f"{f.ph:.1f} at {f.volume_ml:.0f}" for f in find_inflections(list(volumes), list(ph)))
        lines.append(f"| {label} | {volumes[np.argmax(ph >= 12.0)]:.0f} mL (4 mL doses) | {found} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(response_tables())
