"""The settings chosen for a perception learnt from a recording with calibrated cameras, on validation seeds
100000-100099 (benchmarks/results/pick_place_from_recording.json), and the renders' heatmap weight. Pixel sizes
are at 128 px and scale with the image (`model.at_image_size`). Torch-free, so the CLI can show them as defaults."""

RECORDING_SHIFT_PX = 10
RECORDING_HEATMAP_WEIGHT = 1.0
RECORDING_RELOCATE = 0.5
RECORDING_LOCATE_PX = 24
RECORDING_FIND_OBJECT = True
RECORDING_ARM_REFERENCE = True
RECORDING_TEST_SHIFT_PX = 1
RECORDING_FRAMES_PER_EPISODE = 8
RECORDING_STEM_POOL = {"wrist": 4}  # as good on three seeds as full resolution, ~a quarter cheaper a step
RENDER_HEATMAP_WEIGHT = 0.1
