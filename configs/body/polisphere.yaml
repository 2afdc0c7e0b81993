# The body's polisphere layout (paper §2.4, Figs. 3-4): the spheres of each body part,
# read by dpm4d_torch.kinematics.polisphere.load_polisphere_layout for the lifting's depth
# evidence, the pictures and the synthetic generator alike. Joints by CAD-60 name. A radius
# is the name of a radius of the body config (configs/body/*.yaml `radii`, fractions of
# height) or a number (fraction of height); [at `from`, at `to`] are interpolated along the
# chain. Fields: dpm4d_torch.kinematics.polisphere.polisphere_spec.
head: {from: HEAD, spheres: 1, radii: head}
neck: {from: NECK, to: HEAD, stop: 0.5, spheres: 3, radii: neck}
torso: {rows: 5, cols: 4, radii: [0.064, 0.07], inset_x: 0.3, inset_top: 0.12}
left_upper_arm: {from: LEFT_SHOULDER, to: LEFT_ELBOW, spheres: 5, radii: [shoulder, elbow]}
left_forearm: {from: LEFT_ELBOW, to: LEFT_HAND, spheres: 6, radii: [elbow, 0.02]}
left_hand: {from: LEFT_HAND, along: [LEFT_ELBOW, LEFT_HAND], length: 0.03, spheres: 2, radii: hand}
right_upper_arm: {from: RIGHT_SHOULDER, to: RIGHT_ELBOW, spheres: 5, radii: [shoulder, elbow]}
right_forearm: {from: RIGHT_ELBOW, to: RIGHT_HAND, spheres: 6, radii: [elbow, 0.02]}
right_hand: {from: RIGHT_HAND, along: [RIGHT_ELBOW, RIGHT_HAND], length: 0.03, spheres: 2, radii: hand}
left_thigh: {from: LEFT_HIP, to: LEFT_KNEE, spheres: 7, radii: [hip, knee]}
left_shin: {from: LEFT_KNEE, to: LEFT_FOOT, spheres: 7, radii: [knee, 0.025]}
left_foot: {from: LEFT_FOOT, along: facing, length: 0.07, spheres: 3, radii: foot}
right_thigh: {from: RIGHT_HIP, to: RIGHT_KNEE, spheres: 7, radii: [hip, knee]}
right_shin: {from: RIGHT_KNEE, to: RIGHT_FOOT, spheres: 7, radii: [knee, 0.025]}
right_foot: {from: RIGHT_FOOT, along: facing, length: 0.07, spheres: 3, radii: foot}
