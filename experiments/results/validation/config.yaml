name: small
description: FEM (linear tets) against the free-free bar, free sphere and free square
  plate at coarse meshes; plain steel and wooden bars against the FluidR3 glockenspiel
  and xylophone.
fem:
  cases:
  - bar
  - sphere
  - plate
  material: steel
  backend: tetgen
  tet_order: 1
  at_default_cases:
  - bar
  - sphere
  - plate
  bar:
    length_m: 0.4
    thickness_m: 0.02
    resolutions:
    - 0.035
    - 0.025
    - 0.0175
    - 0.0125
    - 0.01
    n_bending: 3
  sphere:
    radius_m: 0.1
    resolutions:
    - 0.14
    - 0.1
    - 0.07
    - 0.05
    n_multiplets: 5
  plate:
    side_m: 0.3
    thickness_m: 0.03
    resolutions:
    - 0.05
    - 0.035
    - 0.025
    n_modes: 5
recordings:
  enabled: true
  soundfont: /usr/share/sounds/sf2/FluidR3_GM.sf2
  include_looped: true
  sample_rate_hz: 44100
  duration_s: 1.0
  peaks:
    window_s: 0.6
    threshold_db: -45.0
    prominence_db: 10.0
    min_spacing: 0.1
    f1_search_cents: 100.0
    n_partials: 5
    max_freq_hz: 18000.0
  instruments:
    glockenspiel:
      notes:
      - 84
      - 79
      - 87
      - 91
      - 96
      bar:
        material: steel
        length_m: 0.2
        width_m: 0.025
        thickness_m: 0.008
        resolution: 0.015
        strike:
        - 0.15
        - 0.3
        contact_duration_s: 0.0001
        mode_budget: 80
    xylophone:
      notes:
      - 72
      - 54
      - 60
      - 66
      - 78
      bar:
        material: wood
        length_m: 0.4
        width_m: 0.04
        thickness_m: 0.022
        resolution: 0.015
        strike:
        - 0.15
        - 0.3
        contact_duration_s: 0.0001
        mode_budget: 80
