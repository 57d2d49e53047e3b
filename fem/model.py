"""The physical model: flux, speed and exchange law -- the one source of truth.

Units are those of the scene (the paper uses lengths in d and times in 1/Γ).
Every function here is written with plain arithmetic, so the same code serves
UFL expressions (the finite-element forms), NumPy arrays (the analytic module,
the characteristics, the diagnostics) and Python floats.

The saturated BCRE system of the seed paper, with h̃ = h − θ_n x:

    ∂h̃/∂t = −E(R) ∂h̃/∂x                     (static phase, uphill wave)
    ∂R/∂t = ∂Q(R)/∂x + E(R) ∂h̃/∂x           (rolling phase, downhill flux Q)

with the flux Q(R) = ∫₀^R v(z) dz and the characteristic speed v(R) = Q'(R).

Velocity laws (the flux of the rolling phase):

    linear     v(R) = Γ(R + d),                Q = Γ(R²/2 + dR)               (seed Eq. vdefinitif)
    constant   v(R) = v₀,                      Q = v₀R                        (Boutreux et al. 1998)
    power      v(R) = Γd^{1−α}(R + d)^α,       Q = Γd^{1−α}[(R+d)^{α+1} − d^{α+1}]/(α+1)

(the power law is the linear one for α = 1 and a constant velocity Γd for α = 0).

Exchange laws, E(R) = the speed of the uphill wave:

    saturated      E = v_uh                                   (seed Eq. BcrehSature, R ≫ ξ')
    interpolated   E = γRξ'/(R + ξ') = v_uh R/(R + ξ'),  v_uh = γξ'   (seed IV.C, de Gennes)

The interpolated exchange vanishes with R, so the erosion stops where the rolling
layer dies out; it needs a seed layer R(x, 0) = R₀ > 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fem.core.errors import SceneError


def law_speed(c: float, delta: float, alpha: float, R: float) -> float:
    """v(R) = c (R + δ)^α of a velocity law's `speed_law()` (plain arithmetic: compiled loops wrap it)."""
    if alpha == 1.0:
        return c * (R + delta)
    if alpha == 0.0:
        return c
    return c * (R + delta) ** alpha


def law_flux(c: float, delta: float, alpha: float, R: float) -> float:
    """Q(R) = ∫₀^R v of a velocity law's `speed_law()`, in the arithmetic of that law's `flux`."""
    if alpha == 1.0:
        return c * (0.5 * R * R + delta * R)
    if alpha == 0.0:
        return c * R
    a1 = alpha + 1.0
    return c * ((R + delta) ** a1 - delta ** a1) / a1


def interpolated_rate(v_uh: float, xi_prime: float, R: float) -> float:
    """The interpolated exchange E(R) = v_uh R/(R + ξ') (plain arithmetic: compiled loops wrap it)."""
    return v_uh * R / (R + xi_prime)


@dataclass(frozen=True)
class LinearVelocity:
    """Linear velocity profile v(R) = Γ(R + d) (seed Eq. vdefinitif)."""

    gamma: float
    d: float

    def speed(self, R):
        """Characteristic speed v(R) = Q'(R)."""
        return self.gamma * (R + self.d)

    def speed_law(self) -> tuple[float, float, float]:
        """(c, δ, α) with v(R) = c (R + δ)^α (for compiled loops)."""
        return self.gamma, self.d, 1.0

    def flux(self, R):
        """Downhill flux Q(R) = Γ(R²/2 + dR) (seed Eq. loss)."""
        return self.gamma * (0.5 * R * R + self.d * R)



@dataclass(frozen=True)
class ConstantVelocity:
    """Constant velocity v(R) = v₀ (Boutreux, Raphaël, de Gennes 1998)."""

    v0: float

    def speed(self, R):
        return self.v0 + 0.0 * R

    def speed_law(self) -> tuple[float, float, float]:
        return self.v0, 1.0, 0.0

    def flux(self, R):
        return self.v0 * R


@dataclass(frozen=True)
class PowerLawVelocity:
    """Power-law velocity v(R) = Γ d^{1−α} (R + d)^α; α = 1 is the linear profile."""

    gamma: float
    d: float
    alpha: float

    def speed(self, R):
        return self.gamma * self.d ** (1.0 - self.alpha) * (R + self.d) ** self.alpha

    def speed_law(self) -> tuple[float, float, float]:
        return self.gamma * self.d ** (1.0 - self.alpha), self.d, self.alpha

    def flux(self, R):
        a1 = self.alpha + 1.0
        return self.gamma * self.d ** (1.0 - self.alpha) * ((R + self.d) ** a1 - self.d ** a1) / a1


@dataclass(frozen=True)
class SaturatedExchange:
    """Saturated exchange (seed Eq. BcrehSature): ∂h/∂t = v_uh(θ_n − θ)."""

    v_uh: float

    def rate(self, R):
        """Exchange speed E(R); constant for the saturated law."""
        return self.v_uh

    def max_rate(self) -> float:
        return self.v_uh


@dataclass(frozen=True)
class InterpolatedExchange:
    """Interpolated exchange E(R) = γRξ'/(R + ξ') with v_uh = γξ' (seed section IV.C)."""

    v_uh: float
    xi_prime: float

    def rate(self, R):
        return interpolated_rate(self.v_uh, self.xi_prime, R)

    def max_rate(self) -> float:
        return self.v_uh


VelocityLaw = LinearVelocity | ConstantVelocity | PowerLawVelocity
ExchangeLaw = SaturatedExchange | InterpolatedExchange


@dataclass(frozen=True)
class Model:
    """A velocity law, an exchange law and the initial excess slope η = θ_max − θ_n."""

    velocity: VelocityLaw
    exchange: ExchangeLaw
    eta: float

    @property
    def saturated(self) -> bool:
        return isinstance(self.exchange, SaturatedExchange)

    def flux(self, R):
        return self.velocity.flux(R)

    def speed(self, R):
        return self.velocity.speed(R)

    def exchange_rate(self, R):
        return self.exchange.rate(R)

    def h_tilde_initial(self, x):
        """Initial reduced profile h̃(x, 0) = ηx (seed Eq. condinith)."""
        return self.eta * x


@dataclass(frozen=True)
class OpenCell:
    """The paper's open cell: a model on 0 ≤ x ≤ L, fed by nothing at x = L."""

    model: Model
    L: float

    @property
    def d(self) -> float:
        return self.model.velocity.d

    @property
    def gamma(self) -> float:
        return self.model.velocity.gamma

    @property
    def linear(self) -> bool:
        return isinstance(self.model.velocity, LinearVelocity)

    def saturated_equivalent(self) -> "OpenCell":
        """The same cell with the saturated exchange at the same v_uh (whose events name times)."""
        m = self.model
        return OpenCell(Model(m.velocity, SaturatedExchange(m.exchange.v_uh), m.eta), self.L)

    @property
    def v_uh(self) -> float:
        return self.model.exchange.v_uh

    @property
    def eta(self) -> float:
        return self.model.eta


def paper_cell(d: float = 1.0, gamma: float = 1.0, v_uh: float = 3.0,
               eta: float = 0.1, L: float = 1000.0) -> OpenCell:
    """The seed paper's case (v_uh = 3Γd, η = 0.1, L = 1000d) by default."""
    return OpenCell(Model(LinearVelocity(gamma, d), SaturatedExchange(v_uh), eta), L)


# -- the [model] section of a scene file, for both dimensions --------------------------------
@dataclass(frozen=True)
class ModelSpec:
    """The [model] section of a scene (either dimension); `build_model` turns it into a Model."""
    exchange: str = "saturated"   # the exchange law: "saturated" or "interpolated" (needs xi_prime and a seed)
    velocity: str = "linear"      # "linear" v = Γ(R+d), "constant" v = v0, or "power" v = Γd^(1−α)(R+d)^α
    d: float = 1.0                # the grain size d (linear, power)
    gamma: float = 1.0            # the shear rate Γ (linear, power)
    v0: float = 3.0               # the constant velocity (constant)
    alpha: float = 1.5            # the exponent α ≥ 0 (power)
    xi_prime: float = 3.0         # the saturation length ξ' (interpolated); γ = v_uh/ξ'
    v_uh: float = 3.0             # the uphill wave speed v_uh
    eta: float = 0.1              # θ_max − θ_n (rad)


MODEL_KEYS = {"linear": {"d", "gamma"}, "constant": {"v0"}, "power": {"d", "gamma", "alpha"},
              "saturated": set(), "interpolated": {"xi_prime"}}


def unused_model_keys(spec: ModelSpec, given) -> list[str]:
    """The keys given in [model] that its velocity and exchange laws do not use."""
    if spec.velocity not in MODEL_KEYS or spec.exchange not in MODEL_KEYS:
        return []
    needed = MODEL_KEYS[spec.velocity] | MODEL_KEYS[spec.exchange]
    return sorted(set(given) - {"exchange", "velocity", "v_uh", "eta"} - needed)


def refuse_unused_model_keys(spec: ModelSpec, given) -> None:
    """A SceneError naming the [model] keys that its laws do not use (a key given for nothing)."""
    unused = unused_model_keys(spec, given)
    if unused:
        raise SceneError(f"model key(s) {unused} are not used by velocity = {spec.velocity!r} "
                         f"with exchange = {spec.exchange!r}")


def check_model_spec(spec: ModelSpec) -> None:
    """The checks of a [model] section's values (a SceneError names the first bad key)."""
    m = spec
    if m.exchange not in ("saturated", "interpolated"):
        raise SceneError(f"model.exchange {m.exchange!r} is unknown; use 'saturated' or 'interpolated'")
    if m.velocity not in ("linear", "constant", "power"):
        raise SceneError(f"model.velocity {m.velocity!r} is unknown; use 'linear', 'constant' or 'power'")
    for key in ("d", "gamma", "v0", "xi_prime", "v_uh"):
        if getattr(m, key) <= 0:
            raise SceneError(f"model.{key} must be > 0, got {getattr(m, key)}")
    if m.alpha < 0:
        raise SceneError(f"model.alpha must be ≥ 0, got {m.alpha}")
    if not 0 < m.eta < math.pi / 2:
        raise SceneError(f"model.eta must lie in (0, π/2), got {m.eta}")


def model_spec_from_dict(raw: dict) -> ModelSpec:
    """A checked ModelSpec from a scene file's [model] table (the keys of ModelSpec only)."""
    from fem.core.scene_file import section

    spec = section(ModelSpec, "model", raw)
    refuse_unused_model_keys(spec, raw)
    check_model_spec(spec)
    return spec


def build_model(spec: ModelSpec) -> Model:
    """The Model of a [model] section."""
    m = spec
    velocity = {"linear": lambda: LinearVelocity(m.gamma, m.d),
                "constant": lambda: ConstantVelocity(m.v0),
                "power": lambda: PowerLawVelocity(m.gamma, m.d, m.alpha)}[m.velocity]()
    exchange = SaturatedExchange(m.v_uh) if m.exchange == "saturated" else InterpolatedExchange(m.v_uh, m.xi_prime)
    return Model(velocity, exchange, m.eta)
