"""The t interval the on-demand summaries (.ci/course-fading.py, .ci/course-adaptive.py) share."""
import math
import statistics

# Two-sided 97.5 % quantiles of Student's t by degrees of freedom (1–30), then the normal's.
T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
        2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def mean_ci(xs):
    """The mean of `xs` and its 95 % t interval (NaN bounds for fewer than two)."""
    m = statistics.fmean(xs)
    if len(xs) < 2:
        return m, (math.nan, math.nan)
    h = (T975[len(xs) - 2] if len(xs) <= 31 else 1.96) * statistics.stdev(xs) / math.sqrt(len(xs))
    return m, (m - h, m + h)
