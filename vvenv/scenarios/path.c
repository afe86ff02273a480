/* The nearest point of a reference path (vvenv.scenarios.path.ReferencePath.project): the one loop of a
   path projection, which runs twice per env step (the env's lateral error and the driver's).

   Points lo .. hi-1 of the path (x, y) of n points, indices taken modulo n (a loop's window across its
   start); returns the index of the first point of least squared distance to (px, py), or of the first
   point whose distance is NaN (as numpy's argmin). Built without FMA contraction: dx*dx + dy*dy rounds as
   numpy's does. */

int vv_nearest(const double *x, const double *y, int n, int lo, int hi, double px, double py)
{
    int best = -1;
    double least = 0.0;
    int k = ((lo % n) + n) % n; /* the window's first point; then k steps on, wrapping at n */
    for (int i = lo; i < hi; i++, k++) {
        if (k == n)
            k = 0;
        double dx = x[k] - px, dy = y[k] - py;
        double d = dx * dx + dy * dy;
        if (d != d)
            return k;
        if (best < 0 || d < least) {
            best = k;
            least = d;
        }
    }
    return best;
}
