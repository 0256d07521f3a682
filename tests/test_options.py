"""Every options dataclass refuses a typo or an impossible value where it is made (issue 29, item 6)."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil

import pytest

import polypose
from polypose.active.train import TrainOptions
from polypose.calibrate.from_people import SelfCalibrationOptions
from polypose.detect.blazepose import BlazePoseOptions
from polypose.detect.recover import RecoveryOptions
from polypose.edit.propagate import PropagateOptions
from polypose.edit.snap import SnapOptions
from polypose.geometry.bundle import BundleAdjustOptions
from polypose.geometry.temporal import SmoothingOptions
from polypose.match.calibrated import AssociationOptions
from polypose.match.tracking import TrackingOptions
from polypose.reconstruct import ReconstructOptions

BAD = [
    (BundleAdjustOptions, {"loss": "hubr"}, "loss"),
    (BundleAdjustOptions, {"f_scale_px": 0.0}, "f_scale_px"),
    (BundleAdjustOptions, {"f_scale_px": "2"}, "f_scale_px"),
    (BundleAdjustOptions, {"max_nfev": 0}, "max_nfev"),
    (SmoothingOptions, {"order": 0}, "order"),
    (SmoothingOptions, {"cutoff_hz": -6.0}, "cutoff_hz"),
    (TrackingOptions, {"velocity_damping": 1.5}, "velocity_damping"),
    (TrackingOptions, {"max_distance_m": 0.0}, "max_distance_m"),
    (SnapOptions, {"min_inlier_fraction": 2.0}, "min_inlier_fraction"),
    (SnapOptions, {"contour_points": 2}, "contour_points"),
    (PropagateOptions, {"step": 0.0}, "step"),
    (PropagateOptions, {"lambda_s": -1.0}, "lambda_s"),
    (AssociationOptions, {"min_confidence": 1.5}, "min_confidence"),
    (AssociationOptions, {"min_views": 0}, "min_views"),
    (ReconstructOptions, {"min_track_density": 2.0}, "min_track_density"),
    (ReconstructOptions, {"min_track_frames": 0}, "min_track_frames"),
    (SelfCalibrationOptions, {"person_height_m": 0.0}, "person_height_m"),
    (SelfCalibrationOptions, {"n_people": 0}, "n_people"),
    (TrainOptions, {"updates": 0}, "updates"),
    (TrainOptions, {"learning_rate": -1e-4}, "learning_rate"),
    (BlazePoseOptions, {"tiles": 5}, "tiles"),
    (RecoveryOptions, {"seen_gate": 2.0}, "seen_gate"),
]


@pytest.mark.parametrize(("cls", "kwargs", "field"), BAD, ids=[f"{c.__name__}-{f}" for c, _, f in BAD])
def test_a_bad_value_is_refused_naming_its_field(cls, kwargs, field):
    with pytest.raises(ValueError, match=field):
        cls(**kwargs)


def test_defaults_and_optional_fields_pass():
    for cls in {c for c, _, _ in BAD}:
        cls()
    SmoothingOptions(cutoff_hz=None, bone_tolerance=None)  # None turns a stage off
    SelfCalibrationOptions(n_people=None)
    BundleAdjustOptions(loss="linear", irls_rounds=0)


def _options_classes() -> list[type]:
    found = {}
    for info in pkgutil.walk_packages(polypose.__path__, "polypose."):
        module = importlib.import_module(info.name)
        for name, obj in inspect.getmembers(module, inspect.isclass):
            if name.endswith("Options") and dataclasses.is_dataclass(obj) and obj.__module__ == info.name:
                found[f"{info.name}.{name}"] = obj
    return [found[k] for k in sorted(found)]


def test_every_options_class_validates_its_fields():
    classes = _options_classes()
    assert len(classes) >= 16
    missing = [c.__qualname__ for c in classes if "__post_init__" not in vars(c)]
    assert not missing, f"options classes without a __post_init__ check: {missing}"
