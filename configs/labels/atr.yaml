# Label scheme of ATR (18 labels): SCHP's "atr" model. No coat, glove, socks or torso-skin
# labels (coats come out as upper-clothes); adds belt and bag. Format: see cihp.yaml and
# example_custom.yaml.
format: smplicit-label-scheme/1
name: atr
aliases: [schp-atr]
description: ATR human parsing, 18 labels (Liang et al. 2015), as output by SCHP

labels:
  0:  {name: background,    maps_to: background,     color: [0, 0, 0]}
  1:  {name: hat,           maps_to: other,          color: [128, 0, 0]}
  2:  {name: hair,          maps_to: hair,           color: [0, 128, 0]}
  3:  {name: sunglasses,    maps_to: other,          color: [128, 128, 0]}
  4:  {name: upper-clothes, maps_to: upper,          color: [0, 0, 128]}
  5:  {name: skirt,         maps_to: skirt,          color: [128, 0, 128]}
  6:  {name: pants,         maps_to: pants,          color: [0, 128, 128]}
  7:  {name: dress,         maps_to: [upper, skirt], color: [128, 128, 128]}
  8:  {name: belt,          maps_to: other,          color: [64, 0, 0]}
  9:  {name: left-shoe,     maps_to: shoes,          color: [192, 0, 0]}
  10: {name: right-shoe,    maps_to: shoes,          color: [64, 128, 0]}
  11: {name: face,          maps_to: skin,           color: [192, 128, 0], body_part: head}
  12: {name: left-leg,      maps_to: skin,           color: [64, 0, 128], body_part: legs}
  13: {name: right-leg,     maps_to: skin,           color: [192, 0, 128], body_part: legs}
  14: {name: left-arm,      maps_to: skin,           color: [64, 128, 128], body_part: arms}
  15: {name: right-arm,     maps_to: skin,           color: [192, 128, 128], body_part: arms}
  16: {name: bag,           maps_to: other,          color: [0, 64, 0]}
  17: {name: scarf,         maps_to: other,          color: [128, 64, 0]}

# As in cihp.yaml; plus the belt (over the waist of tops, pants and skirts) and the bag
# (carried in front of the torso and hips).
occluders:
  upper: [hair, scarf, belt, bag]
  coat:  [hair, scarf, belt, bag]
  pants: [upper, skirt, shoes, belt, bag]
  skirt: [upper, belt, bag]
  hair:  [hat, sunglasses, scarf]
  shoes: [pants, skirt]
