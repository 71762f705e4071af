#!/bin/bash
# The rate ladders of benchmarks/README.md ("How the ... sample converges in rate"), from the curves
# stored in results/paper_curves/ (each run made by realizations.py as its --note says):
#   bash benchmarks/rate_ladders.sh && python benchmarks/make_readme.py
set -euo pipefail
cd "$(dirname "$0")/.."
C=benchmarks/results/paper_curves; PY=${PYTHON:-python}
A="Cundall damping 0.2 (the presets'), density scaling 4"; Z="Cundall damping 0, density scaling 4"; U="Cundall damping 0.2, no density scaling"; E="Cundall damping 0.2, contact restitution 0.9 (the presets' 0.5), density scaling 4"
j() { local out=""; for f in "$@"; do out="$out,$C/$f.json"; done; echo "${out#,}"; }
pair() { j "$1_realization_0" "$1_realization_1"; }  # two realizations stored by rate_ladder.py
COMMON="Every run a constant-rate triaxial test from the sample's prepared packing of the paper study (prepared with Cundall damping 0.2), seed 0 = that packing, seed k its centres jittered by 1e-9 r_mean (realizations.py), one core each, two at once, the members of one rung its realizations. Cundall damping 0: material.cundall_damping = 0 in the consolidation and the shear (2026-12-18, to 4.2 %)."
$PY benchmarks/rate_ladder.py loose \
 --rung "$A@0.625=$(j paper_0_625_s_study_of_2026_12_17 paper_0_625_s_realization_1 paper_0_625_s_realization_2)" \
 --rung "$A@0.3125=$(j paper_peak_its_timed_study paper_peak_0_3125_s_up_to_4_realization_1 paper_peak_0_3125_s_up_to_4_realization_2)" \
 --rung "$A@0.15625=$(j 0_15625_s_density_scaling_4_loose_realization_0 0_15625_s_density_scaling_4_loose_realization_1 0_15625_s_density_scaling_4_loose_realization_2)" \
 --rung "$A@0.078125=$(j 0_078125_s_density_scaling_4_loose_realization_0 0_078125_s_density_scaling_4_loose_realization_1)" \
 --rung "$A@0.0390625=$(j 0_0390625_s_density_scaling_4_loose_realization_0 0_0390625_s_density_scaling_4_loose_realization_1)" \
 --rung "$Z@0.625=$(pair cundall_damping_0_density_scaling_4_0_625_s_loose)" \
 --rung "$Z@0.3125=$(pair cundall_damping_0_density_scaling_4_0_3125_s_loose)" \
 --rung "$Z@0.15625=$(pair cundall_damping_0_density_scaling_4_0_15625_s_loose)" \
 --rung "$Z@0.078125=$(pair cundall_damping_0_density_scaling_4_0_078125_s_loose)" \
 --rung "$Z@0.0390625=$(pair cundall_damping_0_density_scaling_4_0_0390625_s_loose)" \
 --rung "$U@0.3125=$(j 0_3125_s_unscaled_loose_realization_0 0_3125_s_unscaled_loose_realization_1)" \
 --rung "$E@0.15625=$(pair cundall_damping_0_2_contact_restitution_0_9_the_presets_0_5_density_scaling_4_0_15625_s_loose)" \
 --rung "$E@0.0390625=$(pair cundall_damping_0_2_contact_restitution_0_9_the_presets_0_5_density_scaling_4_0_0390625_s_loose)" \
 --rung "$U@0.15625=$(j 0_15625_s_unscaled_loose_paper_packing 0_15625_s_unscaled_loose_seed_1)" \
 --reading "With the presets' damping 0.2 the peak-window (1-4 %) q falls by 3.0 +- 0.3 % per halving of the rate down to 0.039 /s, while the first window stops falling below about 0.16 /s (48.3 / 48.9 / 48.2 kPa at 0.156 / 0.078 / 0.039 /s). Without Cundall damping the peak window falls half as fast (-1.6 +- 0.5 % per halving; 58.9 / 58.2 / 56.3 / 57.4 / 54.9 kPa from 0.625 /s down) and lies 7-13 % lower at every rate, the gap narrowing from 12.7 % at 0.625 /s to 7.7 % at 0.039 /s; but its first window, where the undamped loose sample already slips (sd 1.9 kPa there against 0.8 with damping), falls by 3.5 +- 1.1 % per halving. With a weaker viscous contact damping (restitution 0.9, Cundall damping 0.2) the peak window falls less from 0.15625 to 0.039 /s (63.0 -> 61.3 kPa, -1.4 +- 0.8 % per halving, two realizations each, against 63.2 -> 59.5 kPa at the presets' 0.5; the two drops differ by 2.0 kPa, 1.6 standard errors: a hint, not settled). So the Cundall damping carries about half of the loose sample's rate dependence in the peak window, the contacts' viscous damping perhaps part of the rest, and with neither damping is any rate within 2 % of the rate 4x slower in both windows (damping 0: 0.3125 /s is +9.0 +- 4.9 / +1.4 +- 2.0 % above 0.078 /s, 0.15625 /s +4.0 +- 4.8 / +2.6 +- 2.1 % above 0.039 /s). The two dampings' peak-window q approach each other as the rate falls, as they would towards a quasi-static limit common to both; where they would meet is beyond the rates run here." \
 --note "Loose (box e = 0.74). $COMMON The 0.625 /s rung of damping 0.2 is the loose test of the paper study (run_all.py --preset paper --cores 2) and two realizations; its 0.3125 /s rung the loose test of the timed paper_peak study (0.3125 /s up to 4 %) and two realizations; the unscaled rungs are the references of the loose section above. Restitution 0.9: material.restitution = 0.9 (the contacts' and the walls' viscous damping, a damping ratio 6.4x below that of 0.5) in the consolidation and the shear, two realizations each (2026-12-18, to 4.2 %)."
$PY benchmarks/rate_ladder.py dense \
 --rung "$A@0.625=$(j paper_0_625_s_study_of_2026_12_17 paper_0_625_s_dense_realization_1 paper_0_625_s_dense_realization_2)" \
 --rung "$A@0.3125=$(j paper_peak_its_timed_study paper_peak_0_3125_s_up_to_4_dense_realization_1 paper_peak_0_3125_s_up_to_4_dense_realization_2)" \
 --rung "$A@0.15625=$(j 0_15625_s_density_scaling_4_dense)" \
 --rung "$Z@0.625=$(pair cundall_damping_0_density_scaling_4_0_625_s_dense)" \
 --rung "$Z@0.15625=$(pair cundall_damping_0_density_scaling_4_0_15625_s_dense)" \
 --rung "$U@0.15625=$(j 0_15625_s_unscaled_dense_paper_packing 0_15625_s_unscaled_dense_seed_1)" \
 --reading "The dense sample meets the bar at the paper preset's rate with either damping: 0.625 /s is +0.3 +- 0.3 / +1.7 +- 0.9 % above 0.15625 /s with damping 0.2 and -0.8 +- 0.3 / +1.2 +- 0.7 % without it. Damping 0 lowers q by 0.7 / 3.2 % at 0.15625 /s (1.8 / 3.7 % at 0.625 /s)." \
 --note "Dense (box e = 0.60). $COMMON The 0.625 /s rung of damping 0.2 is the dense test of the paper study and two realizations, its 0.3125 /s rung that of the timed paper_peak study and two realizations; the unscaled rung is the references of the dense section above."
$PY benchmarks/rate_ladder.py medium \
 --rung "$A@2.5=$(j rate_2_5_s_4 rate_2_5_rerun_1_rank rate_2_5_s_realization_2 rate_2_5_s_realization_3 rate_2_5_s_realization_4)" \
 --rung "$A@1.25=$(j paper_1_25_s_s_4 preset_1_25_s_realization_1 preset_1_25_s_realization_2 preset_1_25_s_realization_3 preset_1_25_s_realization_4)" \
 --rung "$A@0.625=$(j rate_0_625_s_realization_0 rate_0_625_s_realization_1 rate_0_625_s_realization_2 rate_0_625_s_realization_3 rate_0_625_s_realization_4 rate_0_625_s_realization_5)" \
 --rung "$A@0.3125=$(j density_scaling_4_0_3125_s_to_5_realization_0 density_scaling_4_0_3125_s_to_5_realization_1 density_scaling_4_0_3125_s_to_5_realization_2 density_scaling_4_0_3125_s_to_5_realization_3)" \
 --rung "$A@0.15625=$(j density_scaling_4_0_15625_s_to_5_realization_0 density_scaling_4_0_15625_s_to_5_realization_1 density_scaling_4_0_15625_s_to_5_realization_2 density_scaling_4_0_15625_s_to_5_realization_3)" \
 --rung "$Z@2.5=$(j cundall_damping_0_2_5_s_realization_0 cundall_damping_0_2_5_s_realization_1 cundall_damping_0_2_5_s_realization_2)" \
 --rung "$Z@1.25=$(j cundall_damping_0_1_25_s_realization_0 cundall_damping_0_1_25_s_realization_1 cundall_damping_0_1_25_s_realization_2 cundall_damping_0_1_25_s_realization_3)" \
 --rung "$Z@0.625=$(pair cundall_damping_0_density_scaling_4_0_625_s_medium)" \
 --rung "$Z@0.15625=$(pair cundall_damping_0_density_scaling_4_0_15625_s_medium)" \
 --rung "$U@0.625=$(j slow_reference_rate_0_625_s_1)" \
 --rung "$U@0.3125=$(j reference_rate_0_3125_s_1 reference_rate_0_3125_s_1_realization_1)" \
 --rung "$U@0.15625=$(j 4x_slower_than_the_preset_0_15625_s_s_1_realization_0 4x_slower_than_the_preset_0_15625_s_s_1_realization_1 4x_slower_than_the_preset_0_15625_s_s_1_realization_2)" \
 --reading "Without Cundall damping the medium sample's q falls by less than half as much per halving of the rate (-0.6 +- 0.1 / -1.5 +- 0.3 % against -2.0 +- 0.1 / -2.9 +- 0.2 %), so that the paper preset's 0.625 /s is -0.8 +- 0.4 / +2.3 +- 1.4 % from 0.15625 /s (with damping 0.2: +2.3 +- 0.4 / +4.0 +- 0.9 %). The price is a q lower by 2.5 / 6.2 % at 0.15625 /s (5.5 / 7.8 % at 0.625 /s, 7.7 / 10.9 % at 2.5 /s): the gap between the dampings narrows as the rate falls, as for the loose sample. Density scaling 4 moves the damping 0.2 ladder by less than its noise (the unscaled rungs lie within 0.7 kPa of it)." \
 --note "Medium (box e = 0.70). $COMMON The damping 0.2 rungs are the realizations of the paper_speed section (2.5 and 1.25 /s: the presets of before 2026-12-17, 2 MPI ranks; 0.3125 and 0.15625 /s only to 5 %), the damping 0 rungs at 2.5 and 1.25 /s those of that section (the packing of the paper study of 2026-12-16, the same prepared state), the unscaled rungs its references"
# the loose sample's second packing (docs/paper since 2026-12-18): the presets' model against strong viscous contact damping
A2="Cundall damping 0.2, restitution 0.5 (the presets'), density scaling 4"; V="Cundall damping 0, restitution 0.1 (strong viscous contact damping), density scaling 4"
$PY benchmarks/rate_ladder.py loose --tag viscous --title "strong viscous contact damping instead of Cundall damping (2026-12-18 packing)" \
 --rung "$A2@0.625=$(j cundall_damping_0_2_restitution_0_5_the_presets_density_scaling_4_0_625_s_loose_realization_0 cundall_damping_0_2_restitution_0_5_the_presets_density_scaling_4_0_625_s_loose_realization_1 cundall_damping_0_2_restitution_0_5_the_presets_density_scaling_4_0_625_s_loose_realization_2)" \
 --rung "$A2@0.15625=$(pair cundall_damping_0_2_restitution_0_5_the_presets_density_scaling_4_0_15625_s_loose)" \
 --rung "$V@0.625=$(pair cundall_damping_0_restitution_0_1_strong_viscous_contact_damping_density_scaling_4_0_625_s_loose)" \
 --rung "$V@0.15625=$(pair cundall_damping_0_restitution_0_1_strong_viscous_contact_damping_density_scaling_4_0_15625_s_loose)" \
 --note "Loose, the packing of the paper study of 2026-12-18 (docs/paper, the first with portable DEM inputs; box e 0.7428), not the one of the ladder above. Every run a constant-rate triaxial test to 4.2 % from it, seed 0 = that packing, seed k its centres jittered by 1e-9 r_mean (realizations.py, --set triaxial.strain=0.042 --set triaxial.strain_rate=RATE), one core each, two at once, on the AMD EPYC machine of 2026-12-19 (the first 4 min beside a figure job). The presets' 0.625 /s rung is the loose test of that study and seeds 1-2. Strong viscous contact damping: --set material.cundall_damping=0 --set material.restitution=0.1 in the consolidation and the shear (the contacts' and walls' damping ratio 0.59 against 0.22 at the presets' 0.5; LAMMPS' tangential damping follows the normal one), seeds 0-1 at each rate. The question: can a contact damping that dissipates the collapses' kinetic energy replace the Cundall damping, the part of the model behind half of the loose sample's rate dependence (the ladder above), and converge in rate faster?" \
 --reading "No. Without Cundall damping the loose packing does not hold: its consolidation to 100 kPa already compacts it to e 0.710 (0.737 with the presets' damping), and the shear begins with a collapse, q staying at 2-3 kPa up to 0.6 % strain at 0.15625 /s while the sample contracts 2x faster than with the presets' damping. That collapse is all rate: the first window's q doubles from 0.15625 to 0.625 /s (11.2 -> 20.3 kPa, +81 +- 12 %). In the peak window the strong viscous model is within noise of its rate 4x slower (+3.1 +- 2.9 %, 39.1 -> 40.3 kPa), but 33-37 % below the presets' model. So the Cundall damping is what holds the loose structure at this void ratio, not a dissipation a contact damping can stand in for; the lever is closed for the loose sample (dense and medium were not run). On this second packing the presets' model is +2.9 +- 2.9 / +8.3 +- 1.8 % above 0.15625 /s (with density scaling 4 at both rates), against +7.9 +- 1.4 / +6.9 +- 1.1 % on the first: the loose sample's failure of the 2 % bar in the peak window is the protocol's, not one packing's, as for the medium sample."
