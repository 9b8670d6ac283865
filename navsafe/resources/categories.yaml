# navsafe scenario categories (seed paper, Centaur, ICCV 2025, Sec. 4 and Table 4).
# SOURCE: the ten codes, names and their order (the paper's Table 4 columns) are the paper's; the
# one-line definitions and the `nhtsa` mapping are ours (the paper gives none). `nhtsa` lists the
# pre-crash scenarios of the NHTSA typology (Najm et al. 2007, numbers 1-37; the table ships as
# curation/resources/nhtsa/precrash_typology.csv) that a category's frames most often lead into: a
# guide for curators, not a definition.
# Read through navsafe.categories by the world, evaluate, curation, the leaderboard and centaur; a
# label queue offers these, then its own (`navsafe curate category add`), then `none`.
# A token in none of them is `ordinary`.
version: 1
categories:
  - code: RDBT
    name: Roundabout
    definition: Entering, circulating in or leaving a roundabout, yielding to circulating traffic.
    nhtsa: [31, 30]
  - code: YLLT
    name: Yellow light
    definition: A signal turning amber ahead; the ego must decide to stop or to clear the junction.
    nhtsa: [4, 27, 28]
  - code: EXR
    name: Exit ramp
    definition: Leaving a highway or arterial by an exit ramp, with the lane change and slowdown it needs.
    nhtsa: [18, 6, 25]
  - code: UNPL
    name: Unprotected left
    definition: A left turn across oncoming traffic without a protected green arrow.
    nhtsa: [29, 27]
  - code: ENR
    name: Enter ramp
    definition: Merging from an entrance ramp into faster traffic on the main road.
    nhtsa: [18, 16, 22]
  - code: UNTS
    name: Uncommon traffic sign
    definition: A sign or marking that is rare in driving data (temporary, unusual, construction) governs the ego's next move.
    nhtsa: [5, 35, 36]
  - code: OTLC
    name: Overtaking with lane change
    definition: Passing a slower or stopped vehicle by changing into an adjacent (or oncoming) lane and back.
    nhtsa: [18, 20, 24, 26]
  - code: NLA
    name: No lane area
    definition: Driving where there are no lane markings (parking lots, pickup zones, open areas).
    nhtsa: [6, 7, 17, 35]
  - code: BWTH
    name: Bad weather
    definition: Rain, fog, snow, glare or night that degrades the sensors or the road's grip.
    nhtsa: [3, 7, 10]
  - code: YLD
    name: Yielding
    definition: The ego must give way to another road user (pedestrian, cyclist, vehicle with priority).
    nhtsa: [11, 12, 13, 30]
