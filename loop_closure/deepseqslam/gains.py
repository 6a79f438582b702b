"""The integrator start's input gains (``train.integrator_init``), torch-free for the settings."""

# The integrator's input gain. REFERENCE_GAIN (0.3) is the gain the imprinted head's scale is stated
# for, and the one used beside the position steps (``position_ridges``: tanh steps, meant to
# saturate), and where gradient epochs follow (Adam's steps of 1e-3 are sized for its weights; at
# 0.01 they dwarf them). The imprinted matcher without position steps starts at LINEAR_GAIN: at 0.3
# the cell's two tanh per step bent every unit by its share of the frame's common component
# (uncentred CNN embeddings: the mean direction holds most of the norm), so the window state was not
# the ds frames side by side. The diagonal sum of the very features in the state beat the network
# that held them (town seed 2 day -> snow, MobileNet, ds 5: R@1 0.300 against 0.253); at 0.01 the
# state is the ideal concatenation (R@1 0.296, the ideal's; the diagonal's 0.300 differs only at the
# route's first ds - 1 places, which it averages over fewer frames). ``imprint`` scales the head by REFERENCE_GAIN / gain, so the logits
# (and the softmax's sharpness that the session's gates were set with) are what the reference gain
# gives, without the bend.
REFERENCE_GAIN = 0.3
LINEAR_GAIN = 0.01
