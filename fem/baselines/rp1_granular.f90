! f-wave Riemann solver of the saturated open-cell system for Clawpack's classic
! Fortran kernel (pyclaw-mc); see pyclaw_mc.py for the derivation.
!   q = (h~, R),  f(q) = (E h~, -Q(R) - E h~),
!   v(R) = c (R + d)**alpha,  Q(R) = c ((R + d)**(alpha+1) - d**(alpha+1)) / (alpha + 1)
! (linear law: alpha = 1, c = Gamma; constant velocity: alpha = 0, c = v0).
! The Riemann problem at interface i-1/2 is between qr(:, i-1) and ql(:, i).
subroutine rp1(maxmx, meqn, mwaves, maux, mbc, mx, ql, qr, auxl, auxr, wave, s, amdq, apdq)
    implicit none
    integer, intent(in) :: maxmx, meqn, mwaves, maux, mbc, mx
    double precision, intent(in) :: ql(meqn, 1-mbc:maxmx+mbc), qr(meqn, 1-mbc:maxmx+mbc)
    double precision, intent(in) :: auxl(maux, 1-mbc:maxmx+mbc), auxr(maux, 1-mbc:maxmx+mbc)
    double precision, intent(out) :: wave(meqn, mwaves, 1-mbc:maxmx+mbc), s(mwaves, 1-mbc:maxmx+mbc)
    double precision, intent(out) :: amdq(meqn, 1-mbc:maxmx+mbc), apdq(meqn, 1-mbc:maxmx+mbc)
    double precision :: e_uh, c_v, d_v, alpha
    common /cparam/ e_uh, c_v, d_v, alpha
    integer :: i
    double precision :: hl, rl, hr, rr, fl, fr, dr, vbar, dfh, dfr, beta1, beta2, r2

    do i = 2 - mbc, mx + mbc
        hl = qr(1, i-1)
        rl = qr(2, i-1)
        hr = ql(1, i)
        rr = ql(2, i)
        fl = c_v * ((rl + d_v)**(alpha + 1d0) - d_v**(alpha + 1d0)) / (alpha + 1d0)
        fr = c_v * ((rr + d_v)**(alpha + 1d0) - d_v**(alpha + 1d0)) / (alpha + 1d0)
        dr = rr - rl
        if (abs(dr) < 1d-12 * (1d0 + abs(rl))) then
            vbar = c_v * (0.5d0 * (rl + rr) + d_v)**alpha
        else
            vbar = (fr - fl) / dr
        end if
        dfh = e_uh * (hr - hl)
        dfr = -(fr - fl) - dfh
        r2 = -e_uh / (e_uh + vbar)
        beta2 = dfh
        beta1 = dfr - beta2 * r2
        wave(1, 1, i) = 0d0
        wave(2, 1, i) = beta1
        wave(1, 2, i) = beta2
        wave(2, 2, i) = beta2 * r2
        s(1, i) = -vbar
        s(2, i) = e_uh
        amdq(1, i) = 0d0
        amdq(2, i) = beta1
        apdq(1, i) = beta2
        apdq(2, i) = beta2 * r2
    end do
end subroutine rp1
