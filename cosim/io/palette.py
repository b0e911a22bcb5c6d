"""The recording's colours, one for each thing drawn in every view (r, g, b[, a])."""

UAV_COLOR = (66, 133, 244)
TARGET_COLOR = (234, 67, 53)
ESTIMATE_COLOR = (52, 190, 90)
# Thin and translucent, so that the bearing ray along its long axis stays visible.
ELLIPSOID_COLOR = (230, 90, 230, 150)
CLIPPED_COLOR = (255, 150, 0, 110)
BEARING_COLOR = (251, 200, 5)
LOS_COLOR = (140, 140, 140, 160)
FOV_COLOR = (230, 230, 230, 170)
TRUE_COLOR = (200, 200, 200)
BAND_COLOR = (150, 150, 150)
# The IMM's models (Okabe and Ito's colour-blind-safe palette, black swapped for the CV model's
# light grey on the dark background): right turns warm, by rising rate; left turns cool.
CV_MODEL_COLOR = (225, 225, 225)
RIGHT_TURN_COLORS = ((240, 228, 66), (230, 159, 0), (213, 94, 0))
LEFT_TURN_COLORS = ((86, 180, 233), (0, 158, 115), (204, 121, 167))
MORE_MODEL_COLORS = ((0, 114, 178), (255, 140, 200), (160, 120, 60), (150, 150, 255),
                     (120, 220, 120), (255, 255, 255), (140, 90, 200), (90, 210, 200))
SIGMA_COLOR = (52, 190, 90, 130)  # the estimate's +-1 sigma lines: the estimate's, fainter
