"""calib_core: magnetometer bias estimation from orbit geometry, and its companions.

Pure numerical library (numpy, scipy, sgp4, pydantic for the configuration): no web or database
code. Vectors are arrays of shape (N, 3); times are float64 Unix seconds (UTC); fields in nT;
positions in km (TEME). The names below are the library's public face; modules whose names
start with ``_`` are internal.
"""

from ._arrays import BoolArray, FloatArray
from .calibration import (
    AppliedTerms,
    applied_terms,
    calibrate,
    regressor_columns,
    regressor_part_nT,
)
from .config import (
    GAIN_PRESETS,
    METHODS,
    AttitudeLsConfig,
    CompanionConfig,
    EstimationConfig,
    EstimationSettings,
    OrbitGeometryConfig,
    SelectionConfig,
    SensorSettings,
    SpacecraftSettings,
    TwostepConfig,
    mount_matrix,
)
from .constants import SECONDS_PER_DAY
from .context import EstimationInputError, reference_field_mag_nT
from .ephemeris import make_tle, propagate, raan_for_ltan_deg, sun_synchronous_inclination_deg
from .estimate import Comparison, applicable_methods, estimate, estimate_all
from .igrf import dipole_axis_ecef, igrf_ecef, igrf_spherical, igrf_teme, set_igrf_threads
from .oem import Oem, OemError, OemSegment, oem_from_teme, parse_oem, write_oem_kvn
from .omm import (
    OmmElements,
    OmmError,
    parse_omm,
    parse_omm_records,
    parse_omm_text,
    parse_orbit_text,
)
from .result import BiasPolynomial, EstimateResult, ModeBias
from .selection import (
    INDEX_KINDS,
    INDEX_RANGE,
    GeomagneticIndices,
    IndexSeries,
    Selection,
    dipole_latitude_deg,
    select_quiet,
)
from .simulate import (
    ScheduleBlock,
    Simulation,
    SimulationSpec,
    schedule_for,
    simulate,
    storm_amplitude_nT,
    storm_indices,
    true_bias_at,
)
from .telemetry import (
    ALL_COLUMNS,
    EPHEMERIS_COLUMNS,
    HK_PREFIX,
    ONBOARD_COLUMNS,
    OPTIONAL_SCALAR_COLUMNS,
    QUATERNION_COLUMNS,
    REQUIRED_COLUMNS,
    Telemetry,
)
from .timeutil import (
    TIME_MAX_UNIX_S,
    TIME_MIN_UNIX_S,
    iso_to_unix,
    parse_time,
    unix_to_iso,
    unix_to_iso_array,
)
from .tle import Tle, TleError, parse_tle, parse_tle_text

__all__ = [
    "ALL_COLUMNS",
    "EPHEMERIS_COLUMNS",
    "GAIN_PRESETS",
    "HK_PREFIX",
    "INDEX_KINDS",
    "INDEX_RANGE",
    "METHODS",
    "ONBOARD_COLUMNS",
    "OPTIONAL_SCALAR_COLUMNS",
    "QUATERNION_COLUMNS",
    "REQUIRED_COLUMNS",
    "SECONDS_PER_DAY",
    "TIME_MAX_UNIX_S",
    "TIME_MIN_UNIX_S",
    "AppliedTerms",
    "AttitudeLsConfig",
    "BiasPolynomial",
    "BoolArray",
    "CompanionConfig",
    "Comparison",
    "EstimateResult",
    "EstimationConfig",
    "EstimationInputError",
    "EstimationSettings",
    "FloatArray",
    "GeomagneticIndices",
    "IndexSeries",
    "ModeBias",
    "Oem",
    "OemError",
    "OemSegment",
    "OmmElements",
    "OmmError",
    "OrbitGeometryConfig",
    "ScheduleBlock",
    "Selection",
    "SelectionConfig",
    "SensorSettings",
    "Simulation",
    "SimulationSpec",
    "SpacecraftSettings",
    "Telemetry",
    "Tle",
    "TleError",
    "TwostepConfig",
    "applicable_methods",
    "applied_terms",
    "calibrate",
    "dipole_axis_ecef",
    "dipole_latitude_deg",
    "estimate",
    "estimate_all",
    "igrf_ecef",
    "igrf_spherical",
    "igrf_teme",
    "iso_to_unix",
    "make_tle",
    "mount_matrix",
    "oem_from_teme",
    "parse_oem",
    "parse_omm",
    "parse_omm_records",
    "parse_omm_text",
    "parse_orbit_text",
    "parse_time",
    "parse_tle",
    "parse_tle_text",
    "propagate",
    "raan_for_ltan_deg",
    "reference_field_mag_nT",
    "regressor_columns",
    "regressor_part_nT",
    "schedule_for",
    "select_quiet",
    "set_igrf_threads",
    "simulate",
    "storm_amplitude_nT",
    "storm_indices",
    "sun_synchronous_inclination_deg",
    "true_bias_at",
    "unix_to_iso",
    "unix_to_iso_array",
    "write_oem_kvn",
]
