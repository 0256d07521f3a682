"""Who is who: cross-view association (constrained clustering, geometric with a calibration) and tracking."""

from .calibrated import AssociationOptions, FrameAssociation, associate_frame
from .constrained import assign_to_clusters, constrained_kmeans, enforce_min_views

__all__ = ["AssociationOptions", "FrameAssociation", "assign_to_clusters", "associate_frame", "constrained_kmeans",
           "enforce_min_views"]
