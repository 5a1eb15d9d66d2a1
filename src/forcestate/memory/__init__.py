"""Memory: separating true memory from rate dependence over several tests.

``analysis``     per-test effective planes, frequency and amplitude tests, the verdict
                 (:func:`analyse_memory`)
``results``      :class:`TestAnalysis`, :class:`MemoryAnalysis`
``stats``        forcing frequency, HAC covariance, plane fits, chi-square tests
``linear``       the joint linear-memory model (k1, b1, kappa, p; Eqs. 5-6) and mass
``loss``         loss stiffness per amplitude band: rate-independent hysteresis
``report``       the memory figure and HTML report
``hysteresis``   the Bouc-Wen memory term: equation-error and simulation-error fits
``boucwen_sim``  the compiled Bouc-Wen integrator
"""

from forcestate.memory.analysis import analyse_memory, analyse_test
from forcestate.memory.linear import LinearMemoryModel
from forcestate.memory.report import memory_figure, memory_report_html
from forcestate.memory.results import MemoryAnalysis, TestAnalysis
from forcestate.memory.stats import (
    ACF_THRESHOLD,
    DependenceTest,
    amplitude_bands,
    forcing_frequency,
    hac_covariance,
    homogeneity_chi2,
)

__all__ = [
    "ACF_THRESHOLD",
    "DependenceTest",
    "LinearMemoryModel",
    "MemoryAnalysis",
    "TestAnalysis",
    "amplitude_bands",
    "analyse_memory",
    "analyse_test",
    "forcing_frequency",
    "hac_covariance",
    "homogeneity_chi2",
    "memory_figure",
    "memory_report_html",
]
