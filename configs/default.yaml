# Every parameter of the pipeline with its default value (the dataclasses in stages/*.py are
# the source of truth; tests/test_pipeline_e2e.py checks that this file matches them).
# Use:  python run_pipeline.py --images DIR --out DIR --config my.yaml  [stage.key=value ...]
# A YAML file only needs the keys it changes. body.* and garments.* on the command line
# apply to every stage that has them (weights_dir=DIR is short for garments.weights_dir=DIR).

body_input:
  min_score: 0.3              # people whose detection score is below this are dropped

body_registration:            # FrankMocap predictions -> metric bodies (native estimates pass through)
  body:
    model: anny               # anny: fit Anny to FrankMocap's SMPL; smpl: use its parameters (needs smpl_path)
    smpl_path: ""
    num_betas: 10
  focal_factor: 10.0          # assumed focal length, x the longer image side (weak perspective is orthographic)
  max_surface_residual_mm: 30.0  # people registered farther than this from FrankMocap's surface are dropped
  max_joint_residual_mm: 60.0    # ... or farther than this from its joints
  fit:
    iterations: 100           # Adam iterations, the first rigid_iterations move only orientation and translation
    rigid_iterations: 15
    lr: 0.02                  # learning rate of pose (radians) and translation (metres)
    shape_lr_factor: 5.0      # the shape's learning rate is this times lr
    model_points: 2000        # body vertices compared with the target surface
    target_points: 3000       # target surface points per iteration
    joint_weight: 0.5         # weight of the joint term next to the surface term (joints alone: 1)
    pose_prior: 0.002         # weight of |pose - FrankMocap's pose|^2
    shape_prior: 0.002        # weight of |shape - average shape|^2
    seed: 0
  min_labelled_fraction: 0.1  # detections with fewer image points on labelled pixels are left out unregistered

cloth_segmentation:
  scheme: cihp                # label scheme: cihp (also LIP, RP-R-CNN), atr (SCHP-ATR), or a YAML path
  palette: null               # palette file for colour-coded label maps (null: maps hold indices)
  min_region_area: 50         # connected regions of a class smaller than this (pixels) are dropped: unknown for that class
  max_side: 1280              # larger images are fitted at this longer side (maps resampled, camera scaled); 0: full size

person_masks:
  body:
    model: anny               # anny (open default) or smpl (needs smpl_path)
    smpl_path: ""             # your SMPL model file (.pkl or .npz), for model: smpl
    num_betas: 10             # SMPL shape coefficients used
  min_match_iou: 0.1          # a body overlapping its best instance less than this gets a derived mask
  assign_radius_px: 30.0      # derived masks: labelled pixels farther than this from every body stay unowned
  min_person_pixels: 30       # a body owning fewer labelled pixels is left out (not fitted, not drawn)
  min_derived_share: 0.3      # with an instance map: a body no instance matches needs labels over this share of its silhouette
  repeat_mm: 60.0             # bodies closer than this on average (mean vertex distance) are one detection
  share_coverage: 0.5         # merged instance: an unmatched body this much inside an instance another won...
  share_ratio: 0.3            # ...with this many pixels there per pixel of the winner's, shares it

body_refinement:              # each body's pose and translation moved onto its silhouette
  body:
    model: anny
    smpl_path: ""
    num_betas: 10
  cover_classes: [upper, pants, shoes]  # body-hugging classes the body should reach (with skin)
  part_regions:               # body parts the segmentation shows (the scheme's body_part, or shoes) -> regions whose vertices reach them
    head: [head]
    arms: [arms, hands]
    legs: [legs, feet]
    shoes: [feet, legs]
  fit:
    iterations: 100           # Adam iterations (0 = keep the estimates)
    lr: 0.01                  # radians / metres
    outside_weight: 1.0       # weight of "no vertex on background" (mean distance, % of the person's height)
    cover_weight: 1.0         # weight of "skin and cover classes reached" (same units)
    cover_pixels: 3000        # cover pixels drawn per person
    part_weight: 1.0          # weight of each part's "its pixels reached by its vertices" (same units; 0 = parts off)
    part_pixels: 500          # pixels drawn per person and part
    part_gate: 1.0            # a part is refined only if 90 % of its pixels are not within this (% of the height) of it
    pose_prior: 2.0           # weight of |pose - estimate|^2 (radians^2)
    transl_prior: 30.0        # weight of the translation change across the image (metres^2)
    depth_prior: 2000.0       # ... along the camera axis (barely observable in one image)
    seed: 0

fit_garments:
  body:
    model: anny
    smpl_path: ""
    num_betas: 10
  garments:
    model: open               # open (our weights, any body) or official (SMPLicit checkpoints; needs body.model: smpl)
    weights_dir: ""           # open: folder of <cluster>.pt ("" = shipped); official: folder of upperclothes.pth, ...
    clusters_dir: ""          # official: folder of the cluster .npy files ("" = weights_dir/../clusters)
  fit:                        # the paper's Eq. 2, all garments of a person in one batch
    iterations: 50            # Adam iterations at most (the original used 200)
    stop_patience: 8          # stop a garment whose data term improved < stop_tolerance in this many iterations (0 = off)
    stop_tolerance: 0.01
    lr: 0.05                  # initial learning rate of z (the original: 0.01)
    final_lr: 0.0003          # learning rate at the last iteration (exponential decay; original 3e-4)
    lambda_z: 0.001           # weight of |z|^2
    negative_weight: 1.0      # weight of the background / other-class term
    objective: silhouette     # silhouette (per-ray minima hinged at the meshed level) or paper (Eq. 2 as written)
    mesh_resolution: 128      # must equal mesh_layers.resolution (checked): sets the level the objective hinges at
    positive_rays: 350        # rays through pixels of the garment (random subset)
    negative_rays: 250        # rays through negative pixels near the person
    samples_per_ray: 16       # stratified points per ray, in a depth band around the body
    boundary_band_px: 10      # band_fraction of the negative rays come from within this distance of the garment
    band_fraction: 0.5        # share of negative rays in that band around the garment's outline
    person_fraction: 0.0      # share through the person's own other pixels (skin past a sleeve, a shirt inside an open jacket)
    depth_margin: 0.005       # metres behind a body surface at which a point counts as hidden
    min_pixels: 30            # garments with fewer pixels on the person are not fitted
    init_from_prototypes: true  # score the cluster's prototypes as starts too (a coat always starts from the open jacket)
    coat_sleeve_starts: [-3.0, -1.5, 1.5, 3.0]  # a coat also starts from the open jacket moved this many std along z_cut's first direction (sleeves)
    start: regress            # starts of search_clusters: regress (the start regressor's code, codes around it, the mean and the prototypes) or search (rank search_codes drawn codes)
    regress_draws: 16         # with start: regress, codes drawn around the regressed one and ranked with it
    regress_spread: 0.5       # their spread, latent standard deviations
    search_codes: 128         # codes drawn from the latent statistics, scored with the mean and the prototypes as starts
    search_clusters: [upper, pants, skirt]  # clusters searched (hair: its hidden length behind the back is not seen; shoes: no z_cut)
    search_ray_fraction: 0.6  # share of the rays the search ranks those codes on (forward only) and races on
    search_dtype: auto        # precision of that ranking: auto (bfloat16 only where a probe finds this CPU faster in it), float32 or bfloat16; race and fit are float32
    nearest_dtype: auto       # precision of the pass over all points that picks each ray's nearest (auto, float32, bfloat16); loss and gradient there stay float32
    screen_ray_fraction: 0.15 # all searched codes are first screened on this share of the rays ...
    screen_keep: 6            # ... and only this many best ranked on search_ray_fraction (screen_ray_fraction 0: no screening)
    nearest_window: 2         # between full passes, each ray's nearest point is looked for this many samples either side of the last one (0: always a full pass)
    nearest_refresh: 10       # a full nearest-point pass every this many iterations after the race
    race_refresh: 3           # ... and every this many in the race
    race_starts: 2            # the best-ranked starts run Adam side by side ...
    race_iterations: 10       # ... for this many iterations; then each garment goes on from its best start alone
    offset_max: 0.0           # metres a garment may move in its canonical frame, across the camera's axis, for the body's error (fitted without and with it; see offset_keep_ratio)
    offset_keep_ratio: 1.0    # the offset is kept only where its final data term is below this share of the one without
    offset_lr: 0.2            # initial learning rate of the offset's tanh parameter (decayed as z's)
    offset_prior: 0.001       # weight of that parameter's square
    seed: 0                   # seed of the sample points
    per_class:                # per garment class, values replacing the ones above (giving per_class replaces all of it)
      hair: {negative_weight: 2.0, offset_max: 0.05, offset_keep_ratio: 0.62}  # few positive pixels a head: the fitted hair spread past them; a head a few pixels off: the hair may move
      upper: {offset_max: 0.03}  # a torso a few pixels off: the garment may move (coats too: better on the demo, but slower)
      skirt: {start: search, screen_keep: 16, race_starts: 4}  # the skirt start regressor is the weakest: skirts are searched

mesh_layers:
  body:
    model: anny
    smpl_path: ""
    num_betas: 10
  garments:
    model: open               # open (our weights, any body) or official (SMPLicit checkpoints; needs body.model: smpl)
    weights_dir: ""           # open: folder of <cluster>.pt ("" = shipped); official: folder of upperclothes.pth, ...
    clusters_dir: ""          # official: folder of the cluster .npy files ("" = weights_dir/../clusters)
  resolution: 128             # effective marching-cubes grid per axis (narrow band refinement)
  clearance_mm: 3.0           # gap kept between the body and each garment, and between layers
  smooth_iterations: 0        # Laplacian smoothing steps on each garment mesh
  outline:                    # last step: each garment's visible outline moved across the view onto its pixels
    rounds: 2                 # render-and-move rounds; 0 keeps the meshes as the codes give them
    max_step_px: 3.0          # largest step of an outline vertex per round, pixels
    smoothness: 4.0           # edge weight: how far into the mesh an outline's step is carried
    anchor: 0.001             # weight pulling every displacement to zero (an outline vertex weighs 1)
    near_px: 1.0              # vertices this close to the visible outline may be outline vertices, pixels
    depth_margin: 0.002       # what is seen just outside must lie this far behind (m): the garment's own edge
    cg_iterations: 80         # conjugate-gradient iterations of the displacement solve
  band_dtype: auto            # precision of the narrow-band evaluation and the projection's first step (auto, float32, bfloat16)
  projection_grad_dtype: auto # precision of the projection's backward pass (auto, float32, bfloat16)
  color_source: image         # vertex colours of the layers: image (sampled from the photo) or none (flat layer colours)
  vertex_colors:              # how the colours are sampled (smplicit.render.vertex_colors)
    visibility: zbuffer       # zbuffer (one index pass) or raycast (a ray per vertex)
    footprint_px: 1           # median over (2r+1)^2 bilinear taps one pixel apart
    edge_erosion_px: 2        # vertices this close to their layer's or class's region edge are not sampled
    depth_tolerance_m: 0.002  # a surface this much in front of a vertex hides it (m)
    min_facing_cos: 0.1       # vertices seen more grazing than this are not sampled
    backface: auto            # cull, two_sided, or auto (cull on closed meshes)
    smooth_iterations: 10     # neighbour-averaging rounds of the filled (hidden) vertices
    min_visible_vertices: 10  # fewer visible vertices: coloured as if none were seen
    default_color: [128, 128, 128]  # sRGB of a garment with nothing seen and no labelled pixels
  skin_influences: 8          # joints per vertex in the skinned GLBs (8 exact in any pose, 4 within ~2-4.5 mm)

render_check:
  iou_threshold: 0.5          # garments whose silhouette IoU is under this are flagged
  side_view_angle_deg: 90.0   # the side view's rotation about the vertical axis
  rgb_spp: 8                  # samples per pixel of the side- and front-view renders
  overlay_alpha: 0.55         # opacity of the garment labels on the overlay
  use_colors: true            # side and front views in the layers' vertex colours (false: clay)
  thumbnail_size: 256         # longer side of the report's thumbnail, pixels
