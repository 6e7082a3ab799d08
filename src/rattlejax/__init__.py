"""rattlejax: gear-rattle simulation in JAX, fast, for whole ensembles at once.

Float64 is switched on at import (chaotic and long-horizon rattle runs need it); set the environment variable
``RATTLEJAX_FLOAT32=1`` before importing to keep JAX's float32 default.
"""

import os as _os

import jax as _jax

if _os.environ.get("RATTLEJAX_FLOAT32", "0") != "1":
    _jax.config.update("jax_enable_x64", True)

from ._solver.affine_engine import AffineResult as AffineResult, solve_affine as solve_affine
from ._solver.member_engine import solve_affine_members as solve_affine_members
from ._solver.driveline_engine import (
    DrivelineResult as DrivelineResult,
    solve_driveline_ensemble as solve_driveline_ensemble,
)
from ._kernels.backlash import (
    DAMPING_MODES as DAMPING_MODES,
    backlash as backlash,
    contact_indicator as contact_indicator,
)
from ._analysis.bifurcation import (
    BifurcationDiagram as BifurcationDiagram,
    RegimeMap as RegimeMap,
    bifurcation_diagram as bifurcation_diagram,
    detect_period as detect_period,
    regime_map as regime_map,
    sample_cycles as sample_cycles,
)
from ._kernels.clutch import DualStageClutch as DualStageClutch
from ._models.driveline import (
    Driveline3DOF as Driveline3DOF,
    Driveline4DOF as Driveline4DOF,
    DrivelineParameters as DrivelineParameters,
    equivalent_input_inertia as equivalent_input_inertia,
)
from ._models.driveline_defaults import (
    DEFAULT_NOMINAL_LOAD as DEFAULT_NOMINAL_LOAD,
    default_driveline as default_driveline,
    default_driveline_parameters as default_driveline_parameters,
    periodic_rattle_driveline as periodic_rattle_driveline,
)
from ._design.design import DesignResult as DesignResult, grid_search as grid_search, minimise_rattle as minimise_rattle
from ._ensembles.ensemble import (
    PitchSampler as PitchSampler,
    STAT_NAMES as STAT_NAMES,
    member_statistics as member_statistics,
    realisation_key as realisation_key,
    run_ensemble as run_ensemble,
    stack_models as stack_models,
)
from ._solver.event_rk import solve_event_rk as solve_event_rk
from ._ensembles.estimators import (
    exceedance as exceedance,
    mean_ci as mean_ci,
    quantile_ci as quantile_ci,
    variance_ci as variance_ci,
    wilson_ci as wilson_ci,
)
from ._kernels.forcing import EngineTorque as EngineTorque, harmonic_sum as harmonic_sum
from ._models.gear_dimensional import GearRattle1DOFDimensional as GearRattle1DOFDimensional
from ._models.gear_model import (
    GearRattle1DOF as GearRattle1DOF,
    PAPER_B1 as PAPER_B1,
    PAPER_ETA as PAPER_ETA,
    PAPER_MESH_FREQUENCY as PAPER_MESH_FREQUENCY,
    default_gear_pair as default_gear_pair,
)
from ._kernels.geometry import SpurGearPair as SpurGearPair
from ._kernels.iso1328 import (
    ISO1328_EDITION as ISO1328_EDITION,
    pitch_sigma as pitch_sigma,
    single_pitch_tolerance as single_pitch_tolerance,
)
from ._kernels.mesh_cycle import cycle_index as cycle_index
from ._models.model_base import AbstractRattleModel as AbstractRattleModel
from ._analysis.impacts import (
    IMPACT_CLASSES as IMPACT_CLASSES,
    ImpactStatistics as ImpactStatistics,
    impact_statistics as impact_statistics,
    impacts_per_cycle as impacts_per_cycle,
)
from ._dynamics.lyapunov import (
    LyapunovResult as LyapunovResult,
    largest_lyapunov_two_trajectory as largest_lyapunov_two_trajectory,
    lyapunov_map as lyapunov_map,
    lyapunov_spectrum as lyapunov_spectrum,
    plot_lyapunov_map as plot_lyapunov_map,
    lyapunov_traced as lyapunov_traced,
)
from ._dynamics.lyapunov_affine import lyapunov_affine as lyapunov_affine
from ._dynamics.lyapunov_driveline import lyapunov_driveline as lyapunov_driveline
from ._analysis.metrics import (
    NoRattleWarning as NoRattleWarning,
    dynamic_load_factor as dynamic_load_factor,
    rattle_intensity as rattle_intensity,
    rms_dynamic_force as rms_dynamic_force,
    solution_metrics as solution_metrics,
)
from ._models.modes import Modes as Modes, linear_modes as linear_modes, modes_table as modes_table
from ._ensembles.montecarlo import (
    MonteCarloReport as MonteCarloReport,
    iso_pitch_sampler as iso_pitch_sampler,
    member_quantities as member_quantities,
    monte_carlo as monte_carlo,
)
from ._design.objective import RattleObjective as RattleObjective
from ._compile_cache import enable_compilation_cache as enable_compilation_cache
from ._paths import get_path as get_path, scalar_paths as scalar_paths, set_path as set_path, with_pitch as with_pitch
from ._kernels.pitch import PitchDeviations as PitchDeviations
from ._kernels.load_sharing import (
    PITCH_SHARING as PITCH_SHARING,
    pair_mesh_terms as pair_mesh_terms,
    shared_backlash_force as shared_backlash_force,
    shared_contact_factor as shared_contact_factor,
    shared_error as shared_error,
)
from ._analysis.plots import (
    plot_bifurcation as plot_bifurcation,
    plot_distributions as plot_distributions,
    plot_exponent_map as plot_exponent_map,
    plot_impact_class as plot_impact_class,
    plot_regime_map as plot_regime_map,
    plot_sensitivity_curve as plot_sensitivity_curve,
    plot_spectrum as plot_spectrum,
    plot_time_history as plot_time_history,
)
from ._models.reduction import reduce_to_single_dof as reduce_to_single_dof
from ._analysis.reproduce import driveline_rattle_figure as driveline_rattle_figure, reproduce as reproduce
from ._design.sensitivity import (
    Sensitivity as Sensitivity,
    SensitivitySweep as SensitivitySweep,
    plot_sensitivity_sweep as plot_sensitivity_sweep,
    sensitivity as sensitivity,
    sensitivity_sweep as sensitivity_sweep,
)
from ._kernels.smoothing import smooth_ramp as smooth_ramp, smooth_sign as smooth_sign, smooth_step as smooth_step
from ._solver.solution import Solution as Solution
from ._solver.solve import (
    DEFAULT_SOLVER as DEFAULT_SOLVER,
    ENGINES as ENGINES,
    SOLVERS as SOLVERS,
    SOLVER_ORDER as SOLVER_ORDER,
    RattlejaxSolverWarning as RattlejaxSolverWarning,
    SolveConfig as SolveConfig,
    SolverError as SolverError,
    SolverSettings as SolverSettings,
    fixed_grid as fixed_grid,
    poincare_times as poincare_times,
    solve as solve,
    solve_traced as solve_traced,
)
from ._analysis.spectrum import (
    Peak as Peak,
    amplitude_spectrum as amplitude_spectrum,
    find_peaks as find_peaks,
    reference_lines as reference_lines,
)
from ._kernels.stiffness import (
    AbstractMeshStiffness as AbstractMeshStiffness,
    ConstantStiffness as ConstantStiffness,
    SatoStiffness as SatoStiffness,
)

from ._dynamics.periodic_orbit import (
    PeriodicOrbit as PeriodicOrbit,
    periodic_orbit as periodic_orbit,
    shooting_traced as shooting_traced,
)
from ._dynamics.timeseries_lyapunov import (
    TimeSeriesLyapunov as TimeSeriesLyapunov,
    autocorrelation_delay as autocorrelation_delay,
    delay_embedding as delay_embedding,
    largest_lyapunov_timeseries as largest_lyapunov_timeseries,
    plot_divergence as plot_divergence,
)
from ._dynamics.basins import Attractor as Attractor, BasinMap as BasinMap, basins as basins
from ._dynamics.multistability import MultistabilityMap as MultistabilityMap, multistability as multistability
from ._dynamics.continuation import (
    BifurcationPoint as BifurcationPoint,
    Branch as Branch,
    continue_orbit as continue_orbit,
)
from ._dynamics.attractor_lyapunov import AttractorLyapunov as AttractorLyapunov, attractor_lyapunov as attractor_lyapunov

__version__ = "0.1.0"
