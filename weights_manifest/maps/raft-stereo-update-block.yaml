# RAFT-Stereo's update block (princeton-vl/RAFT-Stereo core/update.py, BasicMultiUpdateBlock, and the
# context_zqr_convs of core/raft_stereo.py) onto LiteMatch-IR's head, for a checkpoint written by code
# that names the IR head as RAFT-Stereo does and keeps our names for the rest (the base model and the
# context trunk, which RAFT-Stereo has no counterpart of). `litematch weights import FILE --map
# raft-stereo-update-block --name NAME --variant ir`; docs/architecture.md, "IR conventions".
format: litematch-map/1
description: RAFT-Stereo update block (hidden 128, 4 look-up levels of radius 4) as LiteMatch-IR's head
variant: ir
config:                      # RAFT-Stereo's conventions, so the block runs as it was trained
  ir_gate: none              # D_{t+1} = D_t + dD
  ir_mask: own               # the update block's own convex mask (no residual on the base mask)
  ir_motion_input: raw       # the flow in 1/4-resolution pixels, not disparity / 48
  ir_flow_channels: 2        # (flow_x, flow_y), flow_y = 0 in stereo
  ir_activation: relu
  ir_align_corners: true     # RAFT-Stereo's interp() between GRU levels
rename:
  - {from: 'update_block\.encoder\.convc1\.(weight|bias)', to: 'ir.motion.cost1.\1'}
  - {from: 'update_block\.encoder\.convc2\.(weight|bias)', to: 'ir.motion.cost2.\1'}
  - {from: 'update_block\.encoder\.convf1\.(weight|bias)', to: 'ir.motion.disp1.\1'}
  - {from: 'update_block\.encoder\.convf2\.(weight|bias)', to: 'ir.motion.disp2.\1'}
  - {from: 'update_block\.encoder\.conv\.(weight|bias)', to: 'ir.motion.fuse.\1'}
  # RAFT-Stereo's GRUs are named by stride at n_downsample 3 (08 finest); ours by the levels they run at
  - {from: 'update_block\.gru08\.(conv[zrq])\.(weight|bias)', to: 'ir.gru4.\1.\2'}
  - {from: 'update_block\.gru16\.(conv[zrq])\.(weight|bias)', to: 'ir.gru8.\1.\2'}
  - {from: 'update_block\.gru32\.(conv[zrq])\.(weight|bias)', to: 'ir.gru16.\1.\2'}
  - {from: 'update_block\.flow_head\.(conv[12])\.(weight|bias)', to: 'ir.disp_head.\1.\2'}
  - {from: 'update_block\.mask\.0\.(weight|bias)', to: 'ir.mask_head.conv1.\1'}
  - {from: 'update_block\.mask\.2\.(weight|bias)', to: 'ir.mask_head.conv2.\1'}
  - {from: 'context_zqr_convs\.([0-2])\.(weight|bias)', to: 'ir.context.to_context.\1.\2'}
keep:                        # already named as ours
  - '(e1|e2|fusions|cost_refine|refine)\..*'
  - 'ir\.context\.(inp|downs|levels|to_hidden)\..*'
ignore:                      # RAFT-Stereo's own feature and context encoders: LiteMatch has its own
  - '(fnet|cnet|conv2)\..*'
transforms:
  # the look-up's sample order: RAFT-Stereo samples x - d + k (k = -r..r), so its tap k is our
  # disparity offset -k; reverse the 9 taps within each of the 4 levels
  - tensor: 'ir\.motion\.cost1\.weight'
    ops:
      - {op: reshape, shape: [-1, 4, 9, 1, 1]}
      - {op: flip, dim: 2}
      - {op: reshape, shape: [-1, 36, 1, 1]}
  # flow_x = -disparity: negate what reads it (the flow convolution's first input, and the GRU's
  # input channel 128 + 126 where the motion features end with the flow) ...
  - tensor: 'ir\.motion\.disp1\.weight'
    ops: [{op: scale, factor: -1, dim: 1, index: 0}]
  - tensor: 'ir\.gru4\.conv[zrq]\.weight'
    ops: [{op: scale, factor: -1, dim: 1, index: 254}]
  # ... and what writes it: keep the flow head's x row (its y update is zeroed in stereo), negated
  - tensor: 'ir\.disp_head\.conv2\.(weight|bias)'
    ops:
      - {op: slice, dim: 0, start: 0, stop: 1}
      - {op: scale, factor: -1}
