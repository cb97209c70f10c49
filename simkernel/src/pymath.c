/* Python's float semantics in C: the operators and math functions the simulator uses.
 *
 * Each follows CPython (Objects/floatobject.c, Modules/mathmodule.c) step by step, so a
 * result here is the very double Python computes.  setup.py keeps the compiler from
 * replacing a libm call by an inline expansion (pow(x, 2.0) is not x * x in glibc: about
 * one square in a thousand differs in its last bit).
 */
#include <math.h>

#include "kernel.h"

DEFINE_CONTRACTION_CHECK(rounds_pymath)

/* float_rem: x % y, the remainder with the sign of the divisor */
double py_mod(double vx, double wx)
{
    double mod = fmod(vx, wx);
    if (mod) {
        if ((wx < 0) != (mod < 0))
            mod += wx;
    }
    else {
        mod = copysign(0.0, wx);
    }
    return mod;
}

/* float_floor_div: x // y (CPython's _float_div_mod) */
double py_floordiv(double vx, double wx)
{
    double div, floordiv;
    double mod = fmod(vx, wx);
    div = (vx - mod) / wx;
    if (mod) {
        if ((wx < 0) != (mod < 0)) {
            mod += wx;
            div -= 1.0;
        }
    }
    if (div) {
        floordiv = floor(div);
        if (div - floordiv > 0.5)
            floordiv += 1.0;
    }
    else {
        floordiv = copysign(0.0, vx / wx);
    }
    return floordiv;
}

/* math.atan2 (m_atan2): C99's special cases made explicit, then libm */
double py_atan2(double y, double x)
{
    if (isnan(x) || isnan(y))
        return NAN;
    if (isinf(y)) {
        if (isinf(x)) {
            if (copysign(1., x) == 1.)
                return copysign(0.25 * Py_MATH_PI, y);
            else
                return copysign(0.75 * Py_MATH_PI, y);
        }
        return copysign(0.5 * Py_MATH_PI, y);
    }
    if (isinf(x) || y == 0.) {
        if (copysign(1., x) == 1.)
            return copysign(0., y);
        else
            return copysign(Py_MATH_PI, y);
    }
    return atan2(y, x);
}

/* float_pow (x ** y) for the finite arguments the simulator raises */
double py_pow(double iv, double iw)
{
    int negate = 0;
    double ix;
    if (iw == 0)
        return 1.0;
    if (isnan(iv))
        return iv;
    if (iv == 0.0)
        return fmod(fabs(iw), 2.0) == 1.0 ? iv : 0.0; /* iw > 0 here */
    if (iv < 0.0) {
        iv = -iv;
        negate = fmod(fabs(iw), 2.0) == 1.0;
    }
    if (iv == 1.0)
        return negate ? -1.0 : 1.0;
    ix = pow(iv, iw);
    return negate ? -ix : ix;
}
