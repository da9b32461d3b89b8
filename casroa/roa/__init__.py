"""ROA estimators for a 2-D slice: rays, the paper's sampling method, and a quadtree grid."""

from casroa.roa.geometry import convex_hull as convex_hull
from casroa.roa.geometry import polygon_area as polygon_area
from casroa.roa.grid import GridResult as GridResult
from casroa.roa.grid import GridSettings as GridSettings
from casroa.roa.grid import estimate_grid as estimate_grid
from casroa.roa.rays import RaySettings as RaySettings
from casroa.roa.rays import RaysResult as RaysResult
from casroa.roa.rays import estimate_rays as estimate_rays
from casroa.roa.sampling import SamplingResult as SamplingResult
from casroa.roa.sampling import SamplingSettings as SamplingSettings
from casroa.roa.sampling import estimate_sampling as estimate_sampling
from casroa.roa.slice import Slice2D as Slice2D

__all__ = ["GridResult", "GridSettings", "RaySettings", "RaysResult", "SamplingResult", "SamplingSettings",
           "Slice2D", "convex_hull", "estimate_grid", "estimate_rays", "estimate_sampling", "polygon_area"]
