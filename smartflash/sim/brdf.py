"""Glossy reflectance of the twin: a microfacet specular lobe on top of the Lambertian term.

Definitions (every test and scene means these):

- roughness r in [0.05, 0.6]; the GGX / Trowbridge-Reitz width is alpha = r^2 (the usual
  "perceptual roughness" convention, Burley 2012, "Physically-based shading at Disney").
- Cook-Torrance specular BRDF (Cook & Torrance 1982; Walter, Marschner, Li & Torrance 2007,
  "Microfacet models for refraction through rough surfaces", EGSR):

      f_s(l, v) = k_s * D(h) * G(l, v) * F(v . h) / (4 (n . l) (n . v)),   h = (l + v) / |l + v|

  with the GGX distribution D(h) = alpha^2 / (pi ((n . h)^2 (alpha^2 - 1) + 1)^2) (Walter et
  al. eq. 33), separable Smith shadowing-masking G = G1(l) G1(v),
  G1(x) = 2 (n . x) / ((n . x) + sqrt(alpha^2 + (1 - alpha^2) (n . x)^2)) (eq. 34), and
  Schlick's Fresnel F = F0 + (1 - F0) (1 - v . h)^5 (Schlick 1994).
- k_s in [0, 1] scales the lobe. F0 = 0.04 for dielectrics (refractive index 1.5: glaze,
  varnish, plastic), so the highlight has the light's colour; a metal's F0 is its RGB
  reflectance at normal incidence (e.g. gold (1.0, 0.71, 0.29)), which tints the highlight.
- The diffuse term keeps its meaning: rho / pi with rho the albedo the ground truth reports.

`Specular.factor` is pi f_s (n . l) = k_s pi D G F / (4 n . v), the lobe's counterpart of a
Lambertian surface's rho cos(theta); the renderer's luminance is factor x E / pi, as the
diffuse one is rho E cos(theta) / pi.

Cross-polarisation (`Polariser`): linear film over the LEDs and a crossed analyser on the lens.
A single surface reflection keeps the light's polarisation and is extinguished by the
analyser, except its depolarised fraction; body (diffuse) reflection leaves unpolarised and
passes the analyser like any unpolarised light. A film passes `transmission` of unpolarised
light (about 0.38-0.44 for common linear polariser film, ideal 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DIELECTRIC_F0 = 0.04
LUMA_RGB = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance weights


@dataclass(frozen=True)
class Specular:
    """A GGX lobe: strength k_s (0-1), roughness r (GGX alpha = r^2) and Fresnel F0, a float
    for dielectrics (0.04) or an RGB triple for a metal."""

    ks: float = 0.3
    roughness: float = 0.3
    f0: float | tuple[float, float, float] = DIELECTRIC_F0

    def __post_init__(self) -> None:
        if not 0.0 <= self.ks <= 1.0:
            raise ValueError(f"specular strength k_s must be within [0, 1], got {self.ks}")
        if not 0.01 <= self.roughness <= 1.0:
            raise ValueError(f"roughness must be within [0.01, 1], got {self.roughness}")
        f0 = np.atleast_1d(np.asarray(self.f0, float))
        if f0.shape not in ((1,), (3,)) or np.any((f0 < 0) | (f0 > 1)):
            raise ValueError(f"F0 must be a reflectance or an RGB triple in [0, 1], got "
                             f"{self.f0}")

    @property
    def alpha(self) -> float:
        return self.roughness ** 2

    @property
    def metal(self) -> bool:
        return np.ndim(self.f0) == 1

    def factor(self, n: np.ndarray, light: np.ndarray, v: np.ndarray, channels: int = 1
               ) -> np.ndarray:
        """pi f_s (n . l) per unit irradiance for unit normals, light and view directions
        (m, 3): (m,) or, for a tinted metal on a colour scene, (m, 3). Zero where the light or
        the viewer is below the surface."""
        a2 = self.alpha ** 2
        h = light + v
        h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
        nl = np.einsum("ij,ij->i", n, light)
        nv = np.einsum("ij,ij->i", n, v)
        nh = np.einsum("ij,ij->i", n, h)
        vh = np.clip(np.einsum("ij,ij->i", v, h), 0.0, 1.0)
        front = (nl > 0) & (nv > 0)
        nl, nv = np.clip(nl, 1e-9, 1.0), np.clip(nv, 1e-9, 1.0)
        d = a2 / (np.pi * (nh * nh * (a2 - 1.0) + 1.0) ** 2)
        g = self._g1(nl, a2) * self._g1(nv, a2)
        lobe = np.where(front, self.ks * np.pi * d * g / (4.0 * nv), 0.0)
        schlick = (1.0 - vh) ** 5
        f0 = np.asarray(self.f0, float)
        if not self.metal:
            return lobe * (f0 + (1.0 - f0) * schlick)
        fresnel = f0[None, :] + (1.0 - f0[None, :]) * schlick[:, None]
        if channels == 3:
            return lobe[:, None] * fresnel
        return lobe * (fresnel @ LUMA_RGB)

    @staticmethod
    def _g1(cos: np.ndarray, a2: float) -> np.ndarray:
        return 2.0 * cos / (cos + np.sqrt(a2 + (1.0 - a2) * cos * cos))

    def to_json(self) -> dict:
        return {"model": "ggx-smith-schlick", "ks": self.ks, "roughness": self.roughness,
                "alpha": self.alpha, "f0": self.f0}


@dataclass(frozen=True)
class Polariser:
    """Cross-polarised kit: `depolarised` fraction of the specular light that survives the
    crossed pair (well crossed: 0.01-0.05) and the film's `transmission` of unpolarised light.
    Diffuse light passes both films (transmission^2), room light only the lens film."""

    depolarised: float = 0.02
    transmission: float = 0.42

    def __post_init__(self) -> None:
        if not 0.0 <= self.depolarised <= 1.0:
            raise ValueError(f"depolarised fraction must be within [0, 1], got "
                             f"{self.depolarised}")
        if not 0.0 < self.transmission <= 0.5:
            raise ValueError(f"polariser transmission must be within (0, 0.5], got "
                             f"{self.transmission}")

    @property
    def diffuse(self) -> float:
        return self.transmission ** 2

    @property
    def specular(self) -> float:
        return self.depolarised * self.transmission ** 2

    def to_json(self) -> dict:
        return {"depolarised": self.depolarised, "transmission": self.transmission}
