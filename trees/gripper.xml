<?xml version="1.0" encoding="UTF-8"?>
<!--
  PaperBot kirigami gripper task: cut, place, pull-test and measure one design per trial until
  the planned number of trials is complete. BehaviorTree.CPP 4 format (opens in Groot2);
  `paperbot tree check trees/gripper.xml` validates it against the cell's skills.

  Recovery, from the inside out:
    - a fault while the cell is made ready at the start (an arm error while homing or clearing)
      homes and clears again                                           (prepare_cell_retry)
    - a failed cut discards the torn sheet, brings the cutter back (out of an alarm lock,
      a stuck job) and cuts a new one                                  (cut_retry)
    - a load-cell timeout re-tares and repeats the pull                (pull_retry)
    - anything else that fails in a build (a dropped sheet, a missed corner, an arm error,
      a timeout) lets go, homes the arms, discards the sheet, and the build starts over
      with the same design                                             (build_attempts)
    - when the build attempts are exhausted the trial is recorded failed and the run goes on;
      too many failed trials in a row stop the run (record_failed_trial fails).
  After a trial is recorded, think_ahead starts the optimizer on the next design while the
  cell clears the fixture and parks its arms. Timeouts (msec) are on the cell's clock.
-->
<root BTCPP_format="4" main_tree_to_execute="Gripper">
  <BehaviorTree ID="Gripper">
    <Sequence name="gripper_run">
      <RetryUntilSuccessful name="prepare_cell_retry" num_attempts="3">
        <Timeout name="prepare_cell_timeout" msec="120000">
          <Sequence name="prepare_cell">
            <HomeArms name="home_arms_at_start"/>
            <DiscardCutSheet name="clear_fixture_at_start"/>
          </Sequence>
        </Timeout>
      </RetryUntilSuccessful>
      <Fallback name="run_all_trials">
        <KeepRunningUntilFailure name="trial_loop">
          <Sequence name="one_trial">
            <TrialsRemaining name="trials_remaining"/>
            <Fallback name="trial_or_record_failure">
              <Sequence name="trial_steps">
                <ProposeDesign name="propose_design" design="{design}" trial="{trial}"/>
                <RetryUntilSuccessful name="build_attempts" num_attempts="3">
                  <Fallback name="build_or_recover">
                    <SubTree ID="CutPlacePull" name="build" design="{design}" trial="{trial}"/>
                    <SubTree ID="RecoverCell" name="recover"/>
                  </Fallback>
                </RetryUntilSuccessful>
                <RecordTrial name="record_trial" trial="{trial}"/>
                <AskNextDesign name="think_ahead"/>
                <ForceSuccess name="reset_cell_for_next_trial">
                  <Sequence name="reset_cell">
                    <Timeout name="release_after_timeout" msec="10000">
                      <ReleaseCorners name="release_corners_after"/>
                    </Timeout>
                    <Timeout name="discard_after_timeout" msec="90000">
                      <DiscardCutSheet name="discard_tested_sheet"/>
                    </Timeout>
                    <Timeout name="park_arms_after_timeout" msec="60000">
                      <HomeArms name="park_arms_after"/>
                    </Timeout>
                  </Sequence>
                </ForceSuccess>
              </Sequence>
              <RecordFailedTrial name="record_failed_trial" trial="{trial}"/>
            </Fallback>
          </Sequence>
        </KeepRunningUntilFailure>
        <AllTrialsDone name="all_trials_done"/>
      </Fallback>
      <Timeout name="park_arms_timeout" msec="60000">
        <HomeArms name="park_arms_at_end"/>
      </Timeout>
    </Sequence>
  </BehaviorTree>

  <BehaviorTree ID="CutPlacePull">
    <Sequence name="cut_place_pull">
      <BeginAttempt name="begin_attempt" trial="{trial}"/>
      <RetryUntilSuccessful name="cut_retry" num_attempts="3">
        <Fallback name="cut_or_discard">
          <Timeout name="cut_timeout" msec="90000">
            <Cut name="cut_sheet" design="{design}"/>
          </Timeout>
          <Sequence name="discard_torn_sheet">
            <Timeout name="discard_torn_timeout" msec="90000">
              <DiscardCutSheet name="discard_torn"/>
            </Timeout>
            <Timeout name="recover_cutter_timeout" msec="60000">
              <RecoverCutter name="recover_cutter"/>
            </Timeout>
            <AlwaysFailure name="cut_again"/>
          </Sequence>
        </Fallback>
      </RetryUntilSuccessful>
      <Timeout name="pick_sheet_timeout" msec="30000">
        <PickSheet name="pick_sheet"/>
      </Timeout>
      <Timeout name="place_timeout" msec="30000">
        <PlaceOnFixture name="place_on_fixture"/>
      </Timeout>
      <Timeout name="grasp_timeout" msec="30000">
        <GraspCorners name="grasp_corners"/>
      </Timeout>
      <RetryUntilSuccessful name="pull_retry" num_attempts="2">
        <Sequence name="tare_pull_measure">
          <Timeout name="tare_timeout" msec="5000">
            <Tare name="tare"/>
          </Timeout>
          <Timeout name="pull_timeout" msec="20000">
            <PullTest name="pull_test" traces="{traces}"/>
          </Timeout>
          <MeasureForce name="measure_force" traces="{traces}" trial="{trial}"/>
        </Sequence>
      </RetryUntilSuccessful>
    </Sequence>
  </BehaviorTree>

  <BehaviorTree ID="RecoverCell">
    <Sequence name="recover_cell">
      <RetryUntilSuccessful name="home_and_discard_retry" num_attempts="3">
        <Sequence name="home_and_discard">
          <Timeout name="home_arms_timeout" msec="60000">
            <HomeArms name="home_arms"/>
          </Timeout>
          <Timeout name="discard_sheet_timeout" msec="90000">
            <DiscardCutSheet name="discard_sheet"/>
          </Timeout>
        </Sequence>
      </RetryUntilSuccessful>
      <AlwaysFailure name="rebuild_from_scratch"/>
    </Sequence>
  </BehaviorTree>

  <TreeNodesModel>
    <Condition ID="AllTrialsDone"/>
    <Action ID="AskNextDesign"/>
    <Action ID="BeginAttempt">
      <input_port name="trial" type="int">trial number</input_port>
    </Action>
    <Action ID="Cut">
      <input_port name="design" type="dict">the trial's design, {parameter: value}</input_port>
    </Action>
    <Action ID="DiscardCutSheet"/>
    <Action ID="GraspCorners"/>
    <Action ID="HomeArms"/>
    <Action ID="MeasureForce">
      <input_port name="traces" type="dict">the pull test's traces</input_port>
      <input_port name="trial" type="int">trial number</input_port>
      <output_port name="force_n" type="double">grip force, N</output_port>
    </Action>
    <Action ID="PickSheet"/>
    <Action ID="PlaceOnFixture"/>
    <Action ID="ProposeDesign">
      <output_port name="design" type="dict">the design to build, {parameter: value}</output_port>
      <output_port name="trial" type="int">its trial number</output_port>
    </Action>
    <Action ID="PullTest">
      <output_port name="traces" type="dict">{t_s, left_n, right_n}</output_port>
    </Action>
    <Action ID="RecordFailedTrial">
      <input_port name="trial" type="int">trial number</input_port>
    </Action>
    <Action ID="RecordTrial">
      <input_port name="trial" type="int">trial number</input_port>
      <output_port name="reward" type="double">the reward told</output_port>
    </Action>
    <Action ID="RecoverCutter"/>
    <Action ID="ReleaseCorners"/>
    <Action ID="Tare"/>
    <Condition ID="TrialsRemaining"/>
  </TreeNodesModel>

</root>
