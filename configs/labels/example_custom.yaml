# A user-defined label scheme: copy this file, edit it, and select it with
#   cloth_segmentation.scheme=path/to/my_scheme.yaml   (or put it in configs/labels/ and use
#   its name or an alias). This example describes a made-up 7-label parser.
#
# Keys:
#   format       always smplicit-label-scheme/1
#   name         the scheme's name (what cloth_segmentation.scheme selects)
#   aliases      optional other names for it
#   description  optional one line
#   labels       EVERY value the parser writes, as  index: {name, maps_to, color}
#     name       unique label name (occluders may refer to it)
#     maps_to    one group (background, skin, other) or one or more garment classes
#                (upper, coat, pants, skirt, hair, shoes); several classes = one pixel belongs
#                to each (a dress is [upper, skirt]). A label cannot be both a group and a
#                garment. coat is fitted with the upper-body model, from the open jacket.
#     color      optional [r, g, b], 0..255: only needed for maps saved as RGB colour images
#                (palette PNGs and greyscale maps are read by index); give it for all labels
#                or none. Colours must be distinct.
#     body_part  optional, skin labels only: the part of the body the label shows (head, arms,
#                legs, torso). The body refinement moves that part onto those pixels
#                (body_refinement.part_regions); one coarse skin label says nothing of parts.
#   occluders    optional: garment class -> names (garment classes, groups or this scheme's
#                label names; a garment class or group name wins over a label of the same
#                name) that may be seen in front of that garment. Those pixels become
#                "unknown" for it when fitting, rather than evidence that it is absent.
#
# A value found in a map but missing from `labels` is an error naming the file and values;
# a label not mapped to anything is an error too (map ignored values to `other`).
format: smplicit-label-scheme/1
name: example_custom
aliases: []
description: example of a user-defined scheme (7 labels)

labels:
  0: {name: background, maps_to: background, color: [0, 0, 0]}
  1: {name: skin,       maps_to: skin,       color: [255, 200, 150]}
  2: {name: hair,       maps_to: hair,       color: [120, 60, 0]}
  3: {name: top,        maps_to: upper,      color: [255, 0, 0]}
  4: {name: trousers,   maps_to: pants,      color: [0, 0, 255]}
  5: {name: footwear,   maps_to: shoes,      color: [255, 255, 0]}
  6: {name: accessory,  maps_to: other,      color: [0, 255, 0]}

# `skin` is left out on purpose: one coarse skin label cannot tell an arm in front of the
# torso (unknown for the top) from bare torso (evidence against the top); with separate arm
# labels, list only the arms, as cihp.yaml does.
occluders:
  upper: [hair, accessory]
  pants: [upper, footwear, accessory]
  hair:  [accessory]
  shoes: [pants]
