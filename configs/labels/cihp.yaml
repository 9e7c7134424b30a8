# Label scheme of CIHP and LIP (20 labels), also what RP-R-CNN and SCHP's LIP/CIHP models output.
# This is the default scheme of the cloth_segmentation stage. The file format is documented in
# smplicit/formats/label_schemes.py and, with every key commented, in example_custom.yaml.
format: smplicit-label-scheme/1
name: cihp
aliases: [lip, rp-r-cnn, rprcnn, schp-lip, schp-cihp]
description: CIHP / LIP human parsing, 20 labels (Gong et al. 2017/2018)

# index: {name, maps_to: one group, or one or more garment classes, color: [r, g, b]
#         [, body_part: the part of the body a skin label shows: head, arms, legs or torso]}
# Garment classes: upper, coat, pants, skirt, hair, shoes. Groups: skin, other, background.
# A dress is both an upper-body garment and a skirt (SMPLicit models it as the two).
# Colours: the PASCAL-VOC bit palette that SCHP writes into its palette PNGs; used only for
# RGB-coded maps (palette PNGs are read by index) and for the debug preview.
labels:
  0:  {name: background,    maps_to: background,     color: [0, 0, 0]}
  1:  {name: hat,           maps_to: other,          color: [128, 0, 0]}
  2:  {name: hair,          maps_to: hair,           color: [0, 128, 0]}
  3:  {name: glove,         maps_to: other,          color: [128, 128, 0]}
  4:  {name: sunglasses,    maps_to: other,          color: [0, 0, 128]}
  5:  {name: upper-clothes, maps_to: upper,          color: [128, 0, 128]}
  6:  {name: dress,         maps_to: [upper, skirt], color: [0, 128, 128]}
  7:  {name: coat,          maps_to: coat,           color: [128, 128, 128]}
  8:  {name: socks,         maps_to: other,          color: [64, 0, 0]}
  9:  {name: pants,         maps_to: pants,          color: [192, 0, 0]}
  10: {name: torso-skin,    maps_to: skin,           color: [64, 128, 0], body_part: torso}
  11: {name: scarf,         maps_to: other,          color: [192, 128, 0]}
  12: {name: skirt,         maps_to: skirt,          color: [64, 0, 128]}
  13: {name: face,          maps_to: skin,           color: [192, 0, 128], body_part: head}
  14: {name: left-arm,      maps_to: skin,           color: [64, 128, 128], body_part: arms}
  15: {name: right-arm,     maps_to: skin,           color: [192, 128, 128], body_part: arms}
  16: {name: left-leg,      maps_to: skin,           color: [0, 64, 0], body_part: legs}
  17: {name: right-leg,     maps_to: skin,           color: [128, 64, 0], body_part: legs}
  18: {name: left-shoe,     maps_to: shoes,          color: [0, 192, 0]}
  19: {name: right-shoe,    maps_to: shoes,          color: [128, 192, 0]}

# garment class -> what may be seen IN FRONT of it (garment classes, groups or label names).
# Where one of these is visible (and the garment's own label is not), the garment may still be
# there, hidden: the fitting stage treats those pixels as unknown for that garment instead of
# as evidence that it is absent. The relation is not symmetric:
# - coat over upper (a jacket over a shirt); never a shirt over a coat.
# - hair over upper and coat (long hair on the shoulders and back).
# - skirt over pants (leggings or trousers under a skirt or dress); pants never lie over a
#   skirt, so pants pixels stay evidence against the skirt.
# - upper and coat over pants and skirt (untucked tops, long coats hide the waistband).
# - pants and skirt over shoes (trouser hems, long skirts); shoes over pants too (boots over
#   tucked-in trousers).
# - gloves over everything held in front of the body; a scarf over the upper garments and
#   the hair; hat and sunglasses over the hair.
# Skin (arms, torso, face, legs) is never listed: where it shows, the garment is not there.
# An arm held in front of the body hides what is behind it, but the fit drops every sample
# point behind a body surface (its depth test), so an arm pixel only says "no garment in
# front of this arm": listing arms made every bare arm unknown to the upper garment, and
# the fitted sleeves ran to the wrists (demo_0103).
occluders:
  upper: [coat, hair, scarf, glove]
  coat:  [hair, scarf, glove]
  pants: [upper, coat, skirt, shoes, glove]
  skirt: [upper, coat, glove]
  hair:  [hat, sunglasses, scarf, glove]
  shoes: [pants, skirt]
