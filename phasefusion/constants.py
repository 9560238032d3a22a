"""Physical and system constants, SI units throughout.

Sources: IS-GPS-200N (GPS signal and orbit constants), NIMA TR8350.2 (WGS-84 ellipsoid).
"""

import math

SPEED_OF_LIGHT_MPS = 299_792_458.0  # IS-GPS-200 20.3.4.3, exact

# GPS carrier frequencies (IS-GPS-200 3.3.1.1) and their wavelengths
FREQ_L1_HZ = 1_575.42e6
FREQ_L2_HZ = 1_227.60e6
WAVELENGTH_L1_M = SPEED_OF_LIGHT_MPS / FREQ_L1_HZ  # ≈ 0.1903 m
WAVELENGTH_L2_M = SPEED_OF_LIGHT_MPS / FREQ_L2_HZ  # ≈ 0.2442 m
GPS_WAVELENGTHS = (WAVELENGTH_L1_M, WAVELENGTH_L2_M)  # m; index 0: L1, 1: L2
GAMMA_L1_L2 = (FREQ_L1_HZ / FREQ_L2_HZ) ** 2  # ionospheric delay ratio L2/L1 (IS-GPS-200 20.3.3.3.3.2)

# WGS-84 ellipsoid (TR8350.2 table 3.1)
WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257_223_563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared

# IS-GPS-200 orbit constants (20.3.3.4.3): these, not the WGS-84 G873 values, go into the
# broadcast-ephemeris algorithm.
GPS_MU_M3PS2 = 3.986_005e14
GPS_OMEGA_E_DOT_RADPS = 7.292_115_146_7e-5
GPS_RELATIVISTIC_F_SPSQRTM = -4.442_807_633e-10  # F = -2 sqrt(mu) / c^2, s / m^(1/2)

SECONDS_PER_WEEK = 604_800.0
SECONDS_PER_DAY = 86_400.0

# Standard surface refractivity for the tropospheric height correction, eq. (5): chi0 = N * 1e-6 with
# the Smith-Weintraub formula N = 77.6 P/T + 3.73e5 e/T^2 at P = 1013.25 hPa, T = 288.15 K and a
# water-vapour pressure of 8.5 hPa (50 % relative humidity at 15 °C): N ≈ 311.
_P_HPA, _T_K, _E_HPA = 1013.25, 288.15, 8.5
SURFACE_REFRACTIVITY = (77.6 * _P_HPA / _T_K + 3.73e5 * _E_HPA / _T_K**2) * 1e-6

DEG = math.pi / 180.0
