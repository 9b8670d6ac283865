# navsafe scenario categories (seed paper, Centaur, ICCV 2025, Sec. 4 and Table 4).
# Categories are data: the label CLI offers these, then `none`, then those added per queue
# (`navsafe curate category add`). `nhtsa` lists the pre-crash scenarios of the NHTSA typology
# (nhtsa/precrash_typology.csv, numbers 1-37) that a category's frames most often lead into;
# the mapping is ours (the paper gives none) and is a guide for curators, not a definition.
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
