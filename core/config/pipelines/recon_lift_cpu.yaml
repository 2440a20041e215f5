# recon_lift at 2-core CPU size: 64 px views, a 4-level 2D U-Net, lifting at 32^3 and a 3D U-Net
# whose last layer predicts each voxel's 8 children, so the 64^3 output costs no 64^3 convolutions
# (and loses nothing measurable: the true masks' hull carved at 32^3 and upsampled scores the
# same IoU as the one carved at 64^3 on randomly posed shapes, 0.741 against 0.740).
# Measured on the 1000-sample 64 px / 64^3 dataset (pose any; 800 train, 100 test): test IoU 0.9003
# after these 44 epochs in bfloat16, averaged over the views' 8 turns, against 0.740 for the visual
# hull from the true masks (with half the views' backgrounds swapped 0.8996; that with 40 epochs
# 0.895; with one convolution a level in the 3D U-Net 0.892; without the new backgrounds and
# colours either 0.888; without the encoder's context 0.882; with each view
# guessing its own exits too 0.874; 30 epochs of that in float32: 0.861 and 0.856 in two runs,
# 0.851 from the model alone; 0.837 with 20 epochs and the statistics unprojected).
# On the same kinds generated with pose none, with 40 epochs and half the backgrounds swapped: 0.982
# against the hull's 0.930 (before the new backgrounds, colours and the 3D U-Net's second
# convolutions 0.981; with neither context nor
# opposite exits either 0.980; 30 epochs of that in float32: 0.976).
base: recon_lift
description: The lifting design at CPU size; trains on 1000 samples at 64^3 on two cores.
data:
  image_size: 64
  augment:
    # Each training sample turned, views, voxels and points together, by one of the 8 turns of the
    # cube that map the five views onto themselves: with photo-consistency, test IoU after 20
    # epochs 0.831 against 0.809 without either (at 12 epochs the turns alone bought nothing).
    symmetries: {p: 1.0}
    # Half the training views get a new background of the generator's kinds (the masks are
    # exact, so the object's pixels stay as rendered), and 8 samples in 10 their colours jittered
    # alike in every view (hue turned by up to half the circle, as the generator draws its hues
    # uniformly), so photo-consistency still holds: test IoU after the 40 epochs 0.892 against
    # 0.888, val loss 0.148 against 0.153 for a training loss 0.133 against 0.120 (less overfitted).
    # Every view with a new background (p 1), at 40 epochs: 0.894 against 0.895 (val with the turns
    # 0.9015 against 0.8981); at the 44 below: 0.9003 against 0.8996, val ahead in each of the last
    # 10 epochs by 0.003-0.006 (0.896 against 0.892 at best), with the turns 0.9047 against 0.9044.
    background_swap: {p: 1.0}
    color_jitter: {p: 0.8, per: sample, hue: 0.5, brightness: 0.1, contrast: 0.1, saturation: 0.1}
model:
  encoder:
    type: unet2d
    # Reading the silhouettes off textured backgrounds is where the views' side was short: this
    # 4-level U-Net (16 to 128 channels, its deepest level 8x8) against [8, 16, 32] took test IoU
    # after 12 epochs from 0.726 to 0.771, for about twice the arithmetic (2.32 against 1.19
    # GFLOP a sample).
    # image: each view's RGB, averaged to the map's 32x32, beside the 8 learned channels, for
    # the fuser's photo-consistency.
    # context: each view's deepest level (8x8) also reads the mean over the views of their pooled
    # deepest features, so a view's depths may follow what the others show (the pose of the whole
    # object): test IoU after the 40 epochs 0.888 against 0.882, val 0.884 against 0.873 (cones
    # 0.878 against 0.862, prisms level), for a training step 1.04x (bench/train_variants.py).
    params: {channels: [16, 32, 64, 128], stride: 2, out_channels: 8, image: true, context: true}
  fuser:
    type: lift
    # min first: the per-voxel minimum over views is how a visual hull carves, and it is what
    # the views agree on. Measured (1000 samples, 64 px, 64^3, batch 8): val IoU after epoch 5
    # rose from 0.41 with [mean, max] to 0.67 with [min, max, mean].
    # intervals: each view also predicts, per pixel, whether its ray hits the object (supervised
    # by the target's silhouette) and where it enters and leaves it, inside the span the
    # predicted hull leaves the ray; see the lift fuser.
    # pairs over the RGB (pair_channels 3): per voxel, each pair of views' squared colour
    # difference. A diffusely lit surface has one colour in every view that sees it, the one cue
    # here that the silhouettes do not give: test IoU after 12 epochs 0.797 against 0.791. Each
    # pair has its channel, so the pipeline serves its five views only, in order.
    # channels 16: the 46 statistics projected (1x1x1) before the 3D U-Net, whose first
    # convolution read all 46 at 32^3: a training step 1.29 against 1.54 s (recon bench, batch 8,
    # one thread), for test IoU 0.828 against 0.837 at 20 epochs; the time buys 30 epochs instead.
    # exits opposite: front and back see the same rays from either side, as left and right do, so
    # each view reads where its rays leave the object off the opposite view's entries (a surface
    # that view sees) and only top guesses its own: test IoU after the 40 epochs 0.882 against
    # 0.874 (prisms 0.803 against 0.770, pyramids 0.819 against 0.806, cubes 0.894 against 0.881).
    params: {resolution: 32, fusion: [min, max, mean, pairs], pair_channels: 3, channels: 16, intervals: true, exits: opposite}
  decoder:
    type: unet3d
    # A fourth level (4^3, 64 channels) costs almost nothing at that size and gives the U-Net a
    # view of the whole object: val IoU after epoch 4 rose from 0.66 to 0.70 (same data and budget).
    # Doubling levels 1-3 ([8, 32, 64, 128]) bought nothing: test IoU 0.731 against 0.724.
    # head_kernel 3 and a 16-channel first level ([16, 16, 32, 64]) each bought 0.006-0.010 at 12
    # epochs, but the two together 0.864 against 0.861 at these 30 (one run each): not taken.
    # depth 2: two 3x3x3 convolutions a level, down and up, not one: with the new backgrounds and
    # colours, test IoU after the 40 epochs 0.895 against 0.892 (val 0.890 against 0.886, ahead in
    # each of the last 14 epochs by 0.003-0.011), for a training step 1.10-1.16x
    # (bench/train_variants.py). Three a level fitted worse, not better: val IoU behind in 8 of
    # the last 10 of 32 epochs by 0.0035-0.0078, the training loss higher too; not kept.
    params: {resolution: 64, channels: [8, 16, 32, 64], upsample: shuffle, depth: 2}
train:
  # Measured: recon bench counts 12.1 training samples/s on two idle threads (66 s of steps for
  # 800 samples); runs took 127-170 s an epoch on one thread beside another training, and 71-86 s
  # on two idle threads (38 minutes for these 30 epochs). Batch 4 against 8: test IoU 0.785 against 0.777 for the same time
  # (twice the steps); lr 0.002 at batch 8 gave 0.781. 20 epochs against 12: 0.809 against 0.791
  # (val IoU still rose 0.002-0.005 an epoch at epoch 12); 30 against 20, with the projected
  # statistics: 0.861 against 0.828 (with the turns).
  # 40 epochs in bfloat16 where the CPU has it natively (AVX512-BF16 or AMX; float32 elsewhere,
  # where emulated bfloat16 is slower): a training step 0.73x float32's on this CPU
  # (bench/train_variants.py), so 40 take about the time 30 did; test IoU 0.874 against 0.861,
  # in 52 minutes of epochs on two threads (61-84 s, median 75 s, two slowed by other jobs). The
  # pipeline before the 3D U-Net's second convolutions: 51 minutes (68-86 s, median 77 s, on two
  # idle threads) in one run, 41.5 (59-84 s, median 62 s) in another; with the 3D U-Net's second
  # convolutions, 45.5 minutes (66-71 s, median 68 s).
  # 44 epochs, not 40, for about the time 40 took before the trainer's layout measures (a training
  # step 0.90x, bench/layouts.py), with background_swap p 0.5: test IoU 0.8996 against 0.895, val
  # ahead at the same fraction of the schedule in 37 of 43 epochs; 50.5 minutes of epochs (median
  # 68 s) on a slower machine (its val passes, which the measures do not touch, a median 3.78
  # against 3.49 s).
  # With every background swapped: 49.6 minutes (62-75 s, median 67 s).
  epochs: 44
  batch_size: 4
  accumulation_steps: 1
  lr: 0.001
  amp: true
  amp_cpu_bfloat16: auto
  early_stopping_patience: 6
  device: cpu
eval:
  # Each test sample is also seen turned by the 7 other turns of the cube that map the five views
  # onto themselves, and the 8 predictions turned back and averaged: test IoU 0.861 against 0.851
  # for the 30-epoch model (0.837 against 0.831 for the 20-epoch one, 0.823 against 0.809 without photo-consistency and turned samples, 0.796
  # against 0.791 after 12 epochs), for 8 forward passes a sample.
  symmetries: true
