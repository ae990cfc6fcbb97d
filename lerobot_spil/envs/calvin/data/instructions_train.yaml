# Training instructions: several paraphrases per CALVIN task (our own sentences).
# Format: task name -> list of sentences. Load your own with --env.instructions_path / InstructionTable.from_file.
rotate_red_block_right:
- rotate the red block to the right
- turn the red block clockwise
- grab the red block and turn it right
- twist the red block towards the right
- spin the red block a quarter turn to the right
- rotate the red block clockwise
rotate_red_block_left:
- rotate the red block to the left
- turn the red block counterclockwise
- grab the red block and turn it left
- twist the red block towards the left
- spin the red block a quarter turn to the left
- rotate the red block anticlockwise
rotate_blue_block_right:
- rotate the blue block to the right
- turn the blue block clockwise
- grab the blue block and turn it right
- twist the blue block towards the right
- spin the blue block a quarter turn to the right
- rotate the blue block clockwise
rotate_blue_block_left:
- rotate the blue block to the left
- turn the blue block counterclockwise
- grab the blue block and turn it left
- twist the blue block towards the left
- spin the blue block a quarter turn to the left
- rotate the blue block anticlockwise
rotate_pink_block_right:
- rotate the pink block to the right
- turn the pink block clockwise
- grab the pink block and turn it right
- twist the pink block towards the right
- spin the pink block a quarter turn to the right
- rotate the pink block clockwise
rotate_pink_block_left:
- rotate the pink block to the left
- turn the pink block counterclockwise
- grab the pink block and turn it left
- twist the pink block towards the left
- spin the pink block a quarter turn to the left
- rotate the pink block anticlockwise
push_red_block_right:
- push the red block to the right
- slide the red block rightwards
- nudge the red block to the right
- shove the red block towards the right
- move the red block right by pushing it
push_red_block_left:
- push the red block to the left
- slide the red block leftwards
- nudge the red block to the left
- shove the red block towards the left
- move the red block left by pushing it
push_blue_block_right:
- push the blue block to the right
- slide the blue block rightwards
- nudge the blue block to the right
- shove the blue block towards the right
- move the blue block right by pushing it
push_blue_block_left:
- push the blue block to the left
- slide the blue block leftwards
- nudge the blue block to the left
- shove the blue block towards the left
- move the blue block left by pushing it
push_pink_block_right:
- push the pink block to the right
- slide the pink block rightwards
- nudge the pink block to the right
- shove the pink block towards the right
- move the pink block right by pushing it
push_pink_block_left:
- push the pink block to the left
- slide the pink block leftwards
- nudge the pink block to the left
- shove the pink block towards the left
- move the pink block left by pushing it
move_slider_left:
- slide the door to the left
- move the sliding door left
- push the cabinet door to the left side
- shift the slider to the left
- drag the sliding panel leftwards
- move the sliding door all the way left
move_slider_right:
- slide the door to the right
- move the sliding door right
- push the cabinet door to the right side
- shift the slider to the right
- drag the sliding panel rightwards
- move the sliding door all the way right
open_drawer:
- open the drawer
- pull the drawer open
- grab the drawer handle and pull
- pull out the drawer
- slide the drawer open
close_drawer:
- close the drawer
- push the drawer shut
- push the drawer closed
- slide the drawer back in
- shut the drawer
lift_red_block_table:
- pick up the red block from the table
- lift the red block off the desk
- grasp the red block and raise it
- take the red block from the table
- raise the red block up from the desk
lift_red_block_slider:
- pick up the red block in the sliding cabinet
- lift the red block off the shelf
- take the red block out of the sliding cabinet
- grasp the red block inside the cabinet
- raise the red block from the cabinet shelf
lift_red_block_drawer:
- pick up the red block in the drawer
- lift the red block out of the drawer
- grab the red block from inside the drawer
- take the red block out of the drawer
- raise the red block from the drawer
lift_blue_block_table:
- pick up the blue block from the table
- lift the blue block off the desk
- grasp the blue block and raise it
- take the blue block from the table
- raise the blue block up from the desk
lift_blue_block_slider:
- pick up the blue block in the sliding cabinet
- lift the blue block off the shelf
- take the blue block out of the sliding cabinet
- grasp the blue block inside the cabinet
- raise the blue block from the cabinet shelf
lift_blue_block_drawer:
- pick up the blue block in the drawer
- lift the blue block out of the drawer
- grab the blue block from inside the drawer
- take the blue block out of the drawer
- raise the blue block from the drawer
lift_pink_block_table:
- pick up the pink block from the table
- lift the pink block off the desk
- grasp the pink block and raise it
- take the pink block from the table
- raise the pink block up from the desk
lift_pink_block_slider:
- pick up the pink block in the sliding cabinet
- lift the pink block off the shelf
- take the pink block out of the sliding cabinet
- grasp the pink block inside the cabinet
- raise the pink block from the cabinet shelf
lift_pink_block_drawer:
- pick up the pink block in the drawer
- lift the pink block out of the drawer
- grab the pink block from inside the drawer
- take the pink block out of the drawer
- raise the pink block from the drawer
place_in_slider:
- put the block you hold in the sliding cabinet
- place the grasped block on the cabinet shelf
- set the block down inside the sliding cabinet
- drop the held block into the cabinet
- put the block on the shelf behind the sliding door
place_in_drawer:
- put the block you hold in the drawer
- place the grasped block inside the drawer
- drop the held block into the drawer
- set the block down in the drawer
- put the block into the open drawer
stack_block:
- put the block on top of the other block
- stack the block you hold on another one
- place the held block onto the other block
- build a tower with the blocks
- set the grasped block on top of a block
unstack_block:
- take the top block off the stack
- remove the block from the top of the other
- unstack the blocks
- lift the upper block off the tower
- take the stacked block down
turn_on_lightbulb:
- turn on the light bulb
- switch the lamp on
- flip the switch to light the bulb
- move the switch to turn the light bulb on
- make the yellow lamp go on
turn_off_lightbulb:
- turn off the light bulb
- switch the lamp off
- flip the switch to put out the bulb
- move the switch to turn the light bulb off
- make the yellow lamp go dark
turn_on_led:
- turn on the green light
- press the button to switch the led on
- push the button so the green lamp lights up
- light up the led
- hit the button to turn the led on
turn_off_led:
- turn off the green light
- press the button to switch the led off
- push the button so the green lamp goes dark
- put out the led
- hit the button to turn the led off
push_into_drawer:
- push the block off the table into the drawer
- shove the block so it drops into the drawer
- slide the block over the edge into the drawer
- sweep the block into the drawer
- nudge the block until it falls in the drawer
