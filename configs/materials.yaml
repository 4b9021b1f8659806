# Materials for physics (density, friction, restitution) and sound (E, nu, density, Rayleigh damping).
#
# Damping convention (as in the original SoundSynth pipeline): C = alpha*K + beta*M, so for a mode of
# angular frequency w the damping ratio is zeta = (alpha*w + beta/w)/2 and its amplitude decays as
# exp(-zeta*w*t).  alpha = damping_stiffness_s (seconds), beta = damping_mass_per_s (1/s).
#
# Damping model per material (damping_model; synth/materials.py):
#   rayleigh     (default, the paper's) zeta = (alpha*w + beta/w)/2
#   loss_factor  zeta = loss_factor/2 for every mode
#   power_law    zeta(f) = damping_zeta_at_1khz * (f / 1 kHz)**damping_exponent  (a fitted curve zeta(f))
# Every material uses rayleigh.  `audible-shapes calibrate` fitted all three to real recordings
# (experiments/results/calibration/results.md, docs/calibration.md): pooled over each material's recordings,
# Rayleigh has the smallest RMS log residual for wood (xylophone, marimba: 0.83 against 0.97 loss factor, 0.85
# power law) and aluminum (pyo strikes: 0.73 / 0.87 / 0.76); for steel (two FluidR3 glockenspiel notes) the power
# law is ahead by 0.04 (0.80 against 0.84), less than the spread between recordings, so no material switches:
# a switch needs a pooled improvement of at least 0.1 (10 % in T60).  The calibrated materials say so in their
# damping_note.  The fitted alpha, beta are not written here: the recordings' decays differ from the
# [SS] values by factors 4-77 (wood and steel decay slower, aluminum faster than tabulated; see results.md),
# and the Sound-20K values stay those of the paper's release.
#
# Sources
#   [SS]  ztzhang/SoundSynth material table (the paper's own release), via ../shared/reference/anchors.md:
#         E, nu, rho, alpha, beta of the seven Sound-20K materials.
#   [ETB] The Engineering ToolBox: "Young's Modulus, Tensile Strength and Yield Strength Values",
#         "Poisson's Ratio", "Densities of Solids", "Friction and Friction Coefficients".
#   [WH]  USDA Forest Products Laboratory, Wood Handbook FPL-GTR-190 (2010), ch. 5, tables 5-3a, 5-4a
#         (red/white oak: MOE 12.5 / 12.3 GPa, nu_LR about 0.35-0.37, specific gravity about 0.6-0.7).
#   [CH]  Cremer, Heckl & Petersson, Structure-Borne Sound (3rd ed. 2005), table of material loss factors
#         (glass 0.0006-0.002, stone and concrete 0.004-0.008, oak and other woods 0.008-0.01).
#         For these materials alpha and beta were chosen so that zeta = eta/2 at 1-2 kHz.
#   [B]   Friction and restitution for the rigid-body engine: values chosen inside the dry static friction
#         ranges of [ETB] and typical drop-test bounce ratios; Bullet is insensitive to their exact value.
#         They are approximate and only used by physics, never by the modal model.
materials:
  ceramic:
    youngs_modulus_pa: 7.4e10
    poisson_ratio: 0.19
    density_kg_m3: 2700
    friction: 0.5
    restitution: 0.55
    damping_stiffness_s: 1.0e-7
    damping_mass_per_s: 5.0
    damping_model: rayleigh
    sound20k: true
    source: "E, nu, rho, alpha, beta [SS]; friction, restitution [B]"
  polystyrene:
    youngs_modulus_pa: 3.5e9
    poisson_ratio: 0.34
    density_kg_m3: 1050
    friction: 0.5
    restitution: 0.45
    damping_stiffness_s: 8.0e-7
    damping_mass_per_s: 30.0
    damping_model: rayleigh
    sound20k: true
    source: "E, nu, rho, alpha, beta [SS]; friction, restitution [B]"
  steel:
    youngs_modulus_pa: 2.0e11
    poisson_ratio: 0.29
    density_kg_m3: 7850
    friction: 0.55
    restitution: 0.6
    damping_stiffness_s: 3.0e-8
    damping_mass_per_s: 5.0
    damping_model: rayleigh
    damping_note: "calibrated on FluidR3 glockenspiel G7, C8 (plain bar mesh): rayleigh kept; power_law ahead by only 0.04 RMS log residual (0.80 vs 0.84); fitted alpha about 0, beta 17-21 1/s"
    sound20k: true
    source: "E, nu, rho, alpha, beta [SS]; friction, restitution [B]"
  mdf:
    youngs_modulus_pa: 4.0e9
    poisson_ratio: 0.29
    density_kg_m3: 615
    friction: 0.45
    restitution: 0.45
    damping_stiffness_s: 5.0e-6
    damping_mass_per_s: 35.0
    damping_model: rayleigh
    sound20k: true
    source: "medium-density fiberboard; E, nu, rho, alpha, beta [SS]; friction, restitution [B]"
  wood:
    youngs_modulus_pa: 1.1e10
    poisson_ratio: 0.25
    density_kg_m3: 750
    friction: 0.45
    restitution: 0.5
    damping_stiffness_s: 2.0e-6
    damping_mass_per_s: 60.0
    damping_model: rayleigh
    damping_note: "calibrated on FluidR3 xylophone C5, F#4 and marimba C4, C5 (undercut bars; plain bar mesh): rayleigh fits best pooled (0.83 vs 0.97 loss_factor, 0.85 power_law); fitted alpha 1.6-2.8e-7 s, beta 11-15 1/s"
    sound20k: true
    source: "E, nu, rho, alpha, beta [SS]; friction, restitution [B]"
  polycarbonate:
    youngs_modulus_pa: 2.6e9
    poisson_ratio: 0.37
    density_kg_m3: 1200
    friction: 0.45
    restitution: 0.55
    damping_stiffness_s: 3.0e-7
    damping_mass_per_s: 4.0
    damping_model: rayleigh
    sound20k: true
    source: "E, nu, rho, alpha, beta [SS]; friction, restitution [B]"
  aluminum:
    youngs_modulus_pa: 6.9e10
    poisson_ratio: 0.334
    density_kg_m3: 2700
    friction: 0.55
    restitution: 0.55
    damping_stiffness_s: 1.0e-7
    damping_mass_per_s: 0.0
    damping_model: rayleigh
    damping_note: "calibrated on the pyo alum1-3 strikes (unknown shape; bar and plate meshes): rayleigh fits best pooled (0.73 vs 0.87 loss_factor, 0.76 power_law); fitted alpha 1.3e-6 s, beta 27 1/s pooled"
    sound20k: true
    source: "E, nu, rho, alpha, beta [SS]; friction, restitution [B]"
  glass:
    youngs_modulus_pa: 7.0e10
    poisson_ratio: 0.22
    density_kg_m3: 2500
    friction: 0.6
    restitution: 0.6
    damping_stiffness_s: 1.5e-7
    damping_mass_per_s: 4.0
    damping_model: rayleigh
    sound20k: false
    source: "soda-lime glass; E, nu, rho [ETB]; alpha, beta from loss factor about 0.0015 [CH]; friction, restitution [B]"
  granite:
    youngs_modulus_pa: 5.0e10
    poisson_ratio: 0.25
    density_kg_m3: 2700
    friction: 0.6
    restitution: 0.5
    damping_stiffness_s: 8.0e-7
    damping_mass_per_s: 10.0
    damping_model: rayleigh
    sound20k: false
    source: "E, nu, rho [ETB]; alpha, beta from loss factor about 0.006 [CH]; friction, restitution [B]"
  slate:
    youngs_modulus_pa: 6.0e10
    poisson_ratio: 0.24
    density_kg_m3: 2800
    friction: 0.6
    restitution: 0.5
    damping_stiffness_s: 8.0e-7
    damping_mass_per_s: 10.0
    damping_model: rayleigh
    sound20k: false
    source: "E (reported 30-100 GPa), nu, rho [ETB]; alpha, beta from loss factor about 0.006 [CH]; friction, restitution [B]"
  oak:
    youngs_modulus_pa: 1.23e10
    poisson_ratio: 0.35
    density_kg_m3: 700
    friction: 0.45
    restitution: 0.5
    damping_stiffness_s: 1.5e-6
    damping_mass_per_s: 40.0
    damping_model: rayleigh
    sound20k: false
    source: "isotropic approximation along the grain: E, nu_LR, rho [WH]; alpha, beta from loss factor about 0.016 [CH]; friction, restitution [B]"
  marble:
    youngs_modulus_pa: 5.5e10
    poisson_ratio: 0.27
    density_kg_m3: 2700
    friction: 0.55
    restitution: 0.5
    damping_stiffness_s: 5.0e-7
    damping_mass_per_s: 8.0
    damping_model: rayleigh
    sound20k: false
    source: "E, nu, rho [ETB]; alpha, beta from loss factor about 0.004 [CH]; friction, restitution [B]"
