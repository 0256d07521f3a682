"""OpenSim's model, marker sets, scaling and IK setups, as Pose2Sim ships them (the ``pose2sim==0.10.49`` wheel).

Fetched with the wheel's sha256 (the one the demo uses) and extracted into the user cache on first use
(``<cache>/opensim_setup/``, with a manifest of every file's sha256); never copied into the repository.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..datasets.pose2sim_demo import fetch_demo_wheel
from ..errors import FileFormatError, PolyposeError
from ..fetch import cache_dir, extract_from_wheel, verify_manifest

PREFIX = "Pose2Sim/OpenSim_Setup/"
MODELS = {"simple": "Model_Pose2Sim_simple.osim"}  # --model NAME → the unscaled model


@dataclass(frozen=True)
class SkeletonSetup:
    """The files of one skeleton: its marker set, scaling setup and IK setup."""

    markers: Path
    scaling: Path
    ik: Path


# polypose's skeleton → the setup files' names in Pose2Sim's folder
SETUP_NAMES = {"BLAZEPOSE33": ("BlazePose", "Blazepose"), "BODY25": ("Body25", "Body25"),
               "COCO17": ("Coco17", "Coco17")}


def setup_dir() -> Path:
    """The extracted ``OpenSim_Setup`` folder (verified against its manifest when extracted)."""
    target = cache_dir() / "opensim_setup"
    if not (target / "manifest.sha256").is_file():
        extract_from_wheel(fetch_demo_wheel(), PREFIX, target)
    return target


def verify_setup() -> list[str]:
    """Files of the extracted setup whose sha256 no longer matches the manifest (empty list = intact)."""
    return verify_manifest(setup_dir())


def model_path(model: str = "simple") -> Path:
    """The unscaled OpenSim model ``model`` (``simple``: Pose2Sim's model without muscles)."""
    if model not in MODELS:
        raise PolyposeError(f"unknown model {model!r}", fix=f"choose one of {', '.join(MODELS)}")
    return _existing(setup_dir() / MODELS[model])


def skeleton_setup(skeleton: str) -> SkeletonSetup:
    """The marker set and setups of a polypose skeleton; one clear error when it has none."""
    if skeleton not in SETUP_NAMES:
        raise PolyposeError(f"the {skeleton} skeleton has no OpenSim marker set",
                            fix=f"kinematics needs one of {', '.join(SETUP_NAMES)} (reconstruct with that detector)")
    markers, setups = SETUP_NAMES[skeleton]
    d = setup_dir()
    return SkeletonSetup(_existing(d / f"Markers_{markers}.xml"), _existing(d / f"Scaling_Setup_Pose2Sim_{setups}.xml"),
                         _existing(d / f"IK_Setup_Pose2Sim_{setups}.xml"))


def _existing(path: Path) -> Path:
    if not path.is_file():
        raise FileFormatError("missing from the extracted OpenSim setup", path,
                              f"delete {path.parent} so that it is extracted again")
    return path
