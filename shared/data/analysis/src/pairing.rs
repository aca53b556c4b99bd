//! Pairing a subject's errors before and after training.
//!
//! The paper's paired t-test compares T1 and T3 samples, but samples of two tracings are not
//! pairs by themselves. Here a pair is the error at the same place on the same shape: for
//! each shape traced in both phases, the error of the first sample whose arc-length
//! progress reaches each point of a grid (every `step_cm` along the path) in each tracing.
//! Matching the place matches the local difficulty (corners, curvature, the distance from
//! the start), and the spacing thins the 1 kHz samples, which are strongly correlated over
//! tens of milliseconds. Neighbouring pairs still are not independent; the report says so.

/// One sample as the analysis needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    pub t_s: f64,
    pub x: f64,
    pub y: f64,
    pub error_cm: f64,
    pub progress_cm: f64,
    pub kappa: f64,
    /// ‖applied force‖, N.
    pub force_n: f64,
    /// The applied force, N.
    pub force: [f64; 2],
}

/// The error at each grid point of arc length (0, step, 2·step, …) the tracing reached;
/// `None` at a point the progress jumped over (a gap in the recording): the next sample is
/// somewhere else.
pub fn at_arc_length(points: &[Point], step_cm: f64) -> Vec<Option<f64>> {
    let mut out = Vec::new();
    let mut next = 0.0;
    for p in points {
        while p.progress_cm >= next {
            let jumped = p.progress_cm >= next + step_cm;
            out.push((!jumped).then_some(p.error_cm));
            next = out.len() as f64 * step_cm;
        }
    }
    out
}

/// Pairs (before, after) at matched arc length, over the shapes traced in both.
pub fn matched_pairs(
    before: &[(&str, &[Point])],
    after: &[(&str, &[Point])],
    step_cm: f64,
) -> (Vec<f64>, Vec<f64>) {
    let (mut b, mut a) = (Vec::new(), Vec::new());
    for (shape, pb) in before {
        let Some((_, pa)) = after.iter().find(|(s, _)| s == shape) else {
            continue;
        };
        let (eb, ea) = (at_arc_length(pb, step_cm), at_arc_length(pa, step_cm));
        for (x, y) in eb.iter().zip(&ea) {
            if let (Some(x), Some(y)) = (x, y) {
                b.push(*x);
                a.push(*y);
            }
        }
    }
    (b, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(progress_cm: f64, error_cm: f64) -> Point {
        Point {
            t_s: 0.0,
            x: 0.0,
            y: 0.0,
            error_cm,
            progress_cm,
            kappa: 0.0,
            force_n: 0.0,
            force: [0.0; 2],
        }
    }

    #[test]
    fn pairs_are_the_same_places_of_the_same_shapes() {
        // Progress 0, 0.3, 0.6, 1.2, 1.3, 2.1 cm; a grid every 0.5 cm: 0, 0.5, 1.0, 1.5, 2.0.
        let t1: Vec<Point> = [
            (0.0, 1.0),
            (0.3, 2.0),
            (0.6, 3.0),
            (1.2, 4.0),
            (1.3, 5.0),
            (2.1, 6.0),
        ]
        .map(|(s, e)| p(s, e))
        .to_vec();
        // 2.1 cm jumps over the point at 1.5 cm: not a place both tracings were.
        assert_eq!(
            at_arc_length(&t1, 0.5),
            [Some(1.0), Some(3.0), Some(4.0), None, Some(6.0)]
        );
        // T3 got less far: only the places both reached are pairs; other shapes are not.
        let t3: Vec<Point> = [(0.0, 0.5), (0.7, 0.6), (1.1, 0.7)]
            .map(|(s, e)| p(s, e))
            .to_vec();
        let other: Vec<Point> = [(0.0, 9.0), (3.0, 9.0)].map(|(s, e)| p(s, e)).to_vec();
        let (b, a) = matched_pairs(
            &[("circle", &t1), ("square", &other)],
            &[("circle", &t3)],
            0.5,
        );
        assert_eq!(b, [1.0, 3.0, 4.0]);
        assert_eq!(a, [0.5, 0.6, 0.7]);
    }
}
