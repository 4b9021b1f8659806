# The training recipe of configs/train/transfer_audio.yaml (docs/transfer.md#the-transfer-recipe): single objects
# and scenes of two or three, the seven Sound-20K materials drawn equally often (balance: materials), struck by a
# drop, a stick or a mallet with double hits and an onset transient, and every object's E, density and damping
# drawn around its material's values.  Coarse linear tets and 1 s clips keep 10,000 clips within minutes on
# 2 cores (docs/modal.md#quadratic-tets says what the coarse tets cost in accuracy).
name: transfer_struck
description: single objects and scenes of two or three, seven materials balanced, struck, material variation
n_clips: 10000
scenarios: [flat_ground_drop_one, table_drop_one, study_floor_one, dining_floor_one, uneven_drop_one,
            flat_ground_toss_two, table_drop_three]
materials: [ceramic, polystyrene, steel, mdf, wood, polycarbonate, aluminum]
balance: materials
duration_s: 1.0
transfer: none
video: false
video_resolution: [64, 64]
appearance: textureless
tet_resolution: 0.1
tet_order: 1
mode_budget: 100
strike:
  strikers: {drop: 1, stick: 1, mallet: 1}
  hardness: [0, 1]
  stick_contact_duration_s: [1.0e-4, 5.0e-4]
  mallet_contact_duration_s: [3.0e-4, 2.0e-3]
  duration_jitter: 0.1
  double_hit_probability: 0.2
  double_hit_delay_s: [0.002, 0.01]
  double_hit_ratio: [0.1, 0.5]
  transient: pulse
  transient_level_db: [-30, -10]
material_variation: documented
sample_rate_hz: 22050          # the networks' rate (av_models.data.prepare_audio resamples to 22,050 Hz)
time_step_s: 0.006666666666666667   # fast's 1/150 s
