"""The knobs of the generator's radar model (`RadarModel`), its two presets and the sensor's own encodings.

- ARS408: the nuScenes radar (Continental ARS 408-21, 77 GHz, clusters, no elevation). Accuracy and
  resolution tables follow the figures of the ARS 408-21 datasheet (near beam: range accuracy about
  0.1 m, azimuth accuracy about 0.3 deg at boresight, 1 deg at 45 deg and 5 deg at 60 deg; range
  resolution about 0.39 m, azimuth resolution about 3.2 / 4.5 / 12.3 deg at 0 / 45 / 60 deg; the near
  beam reaches about 70 m out to 45 deg and about 20 m at 60 deg).
- IMAGING_4D: a 77 GHz 4D imaging radar for the TruckScenes rig: the same model with elevation, finer
  angles and more detections per object. Its figures are approximate defaults, not a datasheet's.

Every figure is a default: the published facts give orders of magnitude, the fields let a user move them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sparc.synth.errors import SynthError

# The ARS 408's cluster quality classes (x_rms, y_rms, vx_rms, vy_rms): class i < 31 is an rms below
# RMS_FIRST * RMS_RATIO**i, a geometric table from 0.005 to 10.0 (m or m/s); 31 means invalid.
RMS_FIRST = 0.005
RMS_LAST = 10.0
RMS_CLASSES = 31  # classes 0..30 carry a value; 31 is "invalid"
RMS_RATIO = (RMS_LAST / RMS_FIRST) ** (1.0 / (RMS_CLASSES - 1))


class RadarModelError(SynthError, ValueError):
    """A RadarModel field is out of its range; the message names the field."""


@dataclass(frozen=True)
class RadarModel:
    """How the generated radar returns, detects, mis-measures and flags; deterministic for a seed."""

    # -- detection and return count
    half_detection_range_m: float  # range at which a 0 dBsm object is detected in half the sweeps
    detection_width_db: float  # SNR spread (dB) of the logistic detection probability
    returns_per_cell: float  # mean extra returns per further resolution cell a detected object spans
    max_returns_per_object: int  # an annotated object's cap per sweep
    max_returns_per_scenery: int  # a building's, wall's, pole's or tree's cap per sweep
    max_points: int  # the sensor's list length: farthest returns dropped beyond it
    corner_fraction: float  # share of an object's returns at its visible corners (strong scatterers)
    scatter_height: tuple[float, float]  # scatterer heights, fractions of the box height (bumpers, wheels)
    # -- radar cross-section (dBsm)
    rcs_instance_sd_db: float  # spread of one object's mean around its class mean (fixed per object)
    rcs_sweep_sd_db: float  # sweep-to-sweep fluctuation of an object's RCS
    rcs_point_sd_db: float  # spread between the returns of one object in one sweep
    rcs_corner_db: float  # corner returns are stronger than flat-face returns by this much
    rcs_specular_db: float  # peak-to-trough aspect swing of a flat-sided box (face-on vs diagonal)
    rcs_front_db: float  # seen from the front a vehicle returns this much (less) than from the rear
    # -- field of view (the format gives the half-angle and the maximum range)
    beam_profile: tuple[tuple[float, float], ...]  # (|azimuth| deg, fraction of the max range reached)
    min_range_m: float
    elevation_fov_deg: float  # half the elevation field of view (4D only)
    # -- measurement noise (standard deviations)
    range_sigma_m: float  # at zero range
    range_sigma_per_m: float  # growth of the range error with range
    azimuth_sigma_deg: tuple[tuple[float, float], ...]  # (|azimuth| deg, sigma deg): worse at the edge
    elevation_sigma_deg: float  # 4D only
    range_resolution_m: float
    azimuth_resolution_deg: tuple[tuple[float, float], ...]  # (|azimuth| deg, cell width deg)
    radial_speed_sigma: float  # m/s, Doppler noise per return
    ego_speed_sigma: float  # m/s, per-sweep error of the ego motion the compensation uses
    # -- occlusion
    occlusion_leak: float  # chance an occluded return still arrives (bounce under the nearer vehicle)
    # -- clutter, multipath, false alarms
    clutter_per_sweep: float  # mean static-world returns (guard rails, kerbs, signs) over the field
    road_clutter_per_sweep: float  # mean weak road-surface returns within road_clutter_range_m
    road_clutter_range_m: float
    clutter_near_objects: float  # mean static returns next to each object in range (road, kerb, manholes)
    ghost_mirror_prob: float  # per object return: a mirror image behind a side reflector
    ghost_double_prob: float  # per object return within ghost_double_range_m: a double bounce
    ghost_double_range_m: float
    false_alarms_per_sweep: float  # mean returns from noise, with random Doppler
    # -- states (fractions)
    low_rcs_margin_db: float  # a return this far below the detection threshold is flagged low RCS
    stopped_prob: float  # a stationary vehicle's returns reported as "stopped" (dyn_prop 7)
    oncoming_prob: float  # an approaching return reported oncoming (else moving)
    crossing_prob: float  # a moving object with little radial speed reported crossing (5 or 6)
    ambiguous_prob: float  # a valid-looking return left Doppler-ambiguous (ambig_state 1, 2 or 4)
    flagged_prob: float  # a return valid but flagged (invalid_state 0x08-0x11)
    mirror_flag_prob: float  # a multipath ghost flagged high mirror probability (invalid_state 0x06)

    def __post_init__(self) -> None:
        for name in ("half_detection_range_m", "detection_width_db", "range_resolution_m"):
            if getattr(self, name) <= 0:
                raise RadarModelError(f"RadarModel.{name} must be positive, got {getattr(self, name)}")

    def detection_probability(self, rcs_db: np.ndarray, r: np.ndarray) -> np.ndarray:
        """(n,) chance a scatterer of RCS rcs_db (dBsm) at range r (m) is detected (radar equation: r^4)."""
        return 1.0 / (1.0 + np.exp(-self.snr_margin(rcs_db, r) / self.detection_width_db))

    def snr_margin(self, rcs_db: np.ndarray, r: np.ndarray) -> np.ndarray:
        """(n,) dB above the 50 % detection threshold."""
        return rcs_db - 40.0 * np.log10(np.maximum(r, 0.1) / self.half_detection_range_m)

    def max_range(self, azimuth: np.ndarray, format_range: float) -> np.ndarray:
        """(n,) range reached at azimuth (rad): the beam profile over the format's maximum."""
        az, frac = np.array(self.beam_profile).T
        return format_range * np.interp(np.degrees(np.abs(azimuth)), az, frac)

    def position_sigma(self, r: np.ndarray, azimuth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(range sigma m, azimuth sigma rad), each (n,), at range r and azimuth (rad)."""
        az, sd = np.array(self.azimuth_sigma_deg).T
        return self.range_sigma_m + self.range_sigma_per_m * r, np.radians(
            np.interp(np.degrees(np.abs(azimuth)), az, sd)
        )

    def azimuth_cell(self, azimuth: np.ndarray) -> np.ndarray:
        """(n,) azimuth resolution (rad) at azimuth (rad)."""
        az, cell = np.array(self.azimuth_resolution_deg).T
        return np.radians(np.interp(np.degrees(np.abs(azimuth)), az, cell))


def rms_class(sigma: np.ndarray) -> np.ndarray:
    """(n,) ARS 408 rms class (0..30) of standard deviations sigma (m or m/s): the smallest class whose
    bound is not below sigma; beyond the table's 10.0 the last class."""
    ratio = np.maximum(np.asarray(sigma, np.float64), 1e-12) / RMS_FIRST
    i = np.ceil(np.log(ratio) / math.log(RMS_RATIO) - 1e-9)
    return np.clip(i, 0, RMS_CLASSES - 1).astype(np.int64)


def rms_bound(cls: np.ndarray) -> np.ndarray:
    """(n,) the rms bound (m or m/s) of ARS 408 rms classes 0..30."""
    return RMS_FIRST * RMS_RATIO ** np.asarray(cls, np.float64)


ARS408 = RadarModel(
    half_detection_range_m=40.0,
    detection_width_db=3.0,
    returns_per_cell=0.45,
    max_returns_per_object=12,
    max_returns_per_scenery=5,
    max_points=200,
    corner_fraction=0.4,
    scatter_height=(0.1, 0.7),
    rcs_instance_sd_db=2.5,
    rcs_sweep_sd_db=3.0,
    rcs_point_sd_db=2.0,
    rcs_corner_db=2.0,
    rcs_specular_db=6.0,
    rcs_front_db=-2.0,
    beam_profile=((0.0, 1.0), (45.0, 1.0), (60.0, 20.0 / 70.0)),
    min_range_m=0.5,
    elevation_fov_deg=90.0,
    range_sigma_m=0.1,
    range_sigma_per_m=0.0012,
    azimuth_sigma_deg=((0.0, 0.3), (45.0, 1.0), (60.0, 5.0)),
    elevation_sigma_deg=0.0,
    range_resolution_m=0.39,
    azimuth_resolution_deg=((0.0, 3.2), (45.0, 4.5), (60.0, 12.3)),
    radial_speed_sigma=0.03,
    ego_speed_sigma=0.05,
    occlusion_leak=0.03,
    clutter_per_sweep=12.0,
    road_clutter_per_sweep=4.0,
    road_clutter_range_m=12.0,
    clutter_near_objects=0.3,
    ghost_mirror_prob=0.06,
    ghost_double_prob=0.04,
    ghost_double_range_m=25.0,
    false_alarms_per_sweep=3.0,
    low_rcs_margin_db=-4.0,
    stopped_prob=0.15,
    oncoming_prob=0.85,
    crossing_prob=0.35,
    ambiguous_prob=0.06,
    flagged_prob=0.06,
    mirror_flag_prob=0.5,
)

IMAGING_4D = dataclasses.replace(
    ARS408,  # the same physics; a 4D imaging radar differs in these figures
    half_detection_range_m=80.0,
    returns_per_cell=0.9,
    max_returns_per_object=30,
    max_returns_per_scenery=10,
    max_points=800,
    corner_fraction=0.35,
    scatter_height=(0.05, 0.9),
    beam_profile=((0.0, 1.0), (45.0, 1.0), (60.0, 0.5)),
    elevation_fov_deg=15.0,
    range_sigma_per_m=0.001,
    azimuth_sigma_deg=((0.0, 0.15), (45.0, 0.5), (60.0, 1.5)),
    elevation_sigma_deg=0.5,
    range_resolution_m=0.2,
    azimuth_resolution_deg=((0.0, 1.5), (45.0, 2.0), (60.0, 4.0)),
    radial_speed_sigma=0.05,
    clutter_per_sweep=40.0,
    road_clutter_per_sweep=10.0,
    road_clutter_range_m=15.0,
    clutter_near_objects=0.5,
    false_alarms_per_sweep=6.0,
)

PRESETS = {"nuscenes": ARS408, "truckscenes": IMAGING_4D}  # by RecordingFormat.radar_fields
